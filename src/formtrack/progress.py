"""Progress reporting for long runs (tqdm on stderr, only when wanted)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def time_progress(
    t_end: float, enabled: bool | None = None, desc: str = "simulating"
) -> Iterator[Callable[[float], None] | None]:
    """Yield a callback ``progress(t)`` driving a tqdm bar up to ``t_end``.

    ``enabled=None`` shows the bar only when stderr is a terminal.
    """
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=float(t_end), desc=desc, unit="s(sim)", leave=False, file=sys.stderr)
    last = [0.0]

    def update(t: float) -> None:
        step = float(t) - last[0]
        if step > 0:
            bar.update(step)
            last[0] = float(t)

    try:
        yield update
    finally:
        bar.close()
