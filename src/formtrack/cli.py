"""The ``formtrack`` command line: a thin adapter over the library.

Exit codes: 0 success (whatever the run's status), 2 bad input (one line on
stderr naming the field and the fix), 130 interrupted (finished results are
written first).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .errors import ScenarioError

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def _fail(message: str) -> None:
    click.echo(f"formtrack: error: {message}", err=True)
    sys.exit(EXIT_BAD_INPUT)


class _Group(click.Group):
    """Turns :class:`ScenarioError` anywhere below into one line and exit code 2."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except ScenarioError as exc:
            _fail(str(exc))


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="formtrack")
def main() -> None:
    """Simulate and analyse formation tracking of heterogeneous multi-agent systems."""


def _progress_flag(f):
    return click.option(
        "--progress/--no-progress",
        default=None,
        help="Show a progress bar (default: only on a terminal).",
    )(f)


def _out_option(help_text: str):
    return click.option(
        "--out",
        "out",
        required=True,
        type=click.Path(file_okay=False, path_type=Path),
        help=help_text,
    )


@main.command()
@click.argument("scenario")
@_out_option("Folder for result.nc, summary.json and the figures.")
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override a scenario field, e.g. --set simulation.t_end=20 (repeatable).",
)
@click.option("--figures/--no-figures", default=True, help="Write PNG figures (default on).")
@_progress_flag
def run(scenario: str, out: Path, overrides: tuple[str, ...], figures: bool, progress) -> None:
    """Run SCENARIO (a YAML path or a bundled name) and write the results into --out."""
    from .plotting import save_run_figures
    from .progress import time_progress
    from .results import save_result
    from .scenario import load_scenario
    from .simulate import simulate

    sc = load_scenario(scenario, overrides)
    report = sc.raise_if_fatal()  # unrealisable, coincident agents, not rigid: exit 2
    for w in report.warnings:
        click.echo(f"formtrack: warning: {w}", err=True)
    with time_progress(sc.settings.t_end, progress, desc=sc.name) as cb:
        res = simulate(sc.system, sc.settings, progress=cb, scenario=sc.to_dict())
    save_result(res, out)
    s = res.summary
    if figures and res.status != "interrupted":
        save_run_figures(res.dataset, out)
    click.echo(
        f"{sc.name}: {s['status']} at t={s['final_time']:.6g} — "
        f"max|φ|={s['final_max_abs_distance_error']:.3g}"
        + (
            f", max|e|={s['final_max_abs_area_error']:.3g}"
            if s["final_max_abs_area_error"] is not None
            else ""
        )
        + (
            f", tracking={s['final_tracking_error']:.3g}"
            if s["final_tracking_error"] is not None
            else ""
        )
        + f"; wrote {out}/result.nc, summary.json"
    )
    if s["status"] in ("collision", "diverged"):
        click.echo(f"formtrack: {s['status']}: {s['message']}", err=True)
    if res.status == "interrupted":
        click.echo("formtrack: interrupted; partial results written", err=True)
        sys.exit(EXIT_INTERRUPTED)


@main.command()
@_out_option("Folder for the runs, the paper's figures and REPORT.md.")
@click.option("--figures/--no-figures", default=True, help="Write PNG figures (default on).")
@_progress_flag
def reproduce(out: Path, figures: bool, progress) -> None:
    """Run the paper's Simulations 1 and 2 (and 2 as printed); write figures and REPORT.md."""
    from .reproduce import reproduce as _reproduce

    results = _reproduce(out, figures=figures, progress=progress, log=click.echo)
    click.echo(f"wrote {out}/REPORT.md")
    if any(r.status == "interrupted" for r in results.values()):
        sys.exit(EXIT_INTERRUPTED)


@main.command()
@click.argument("scenario")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option("--starts", default=40, show_default=True, help="Starts of the realisation search.")
@click.option("--seed", default=0, show_default=True, help="Seed of the realisation search.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a field.")
def check(scenario: str, as_json: bool, starts: int, seed: int, overrides: tuple[str, ...]) -> None:
    """Is SCENARIO well posed? Rigidity, realisations, ambiguity, law and initial state.

    Exit code 0 when well posed, 1 when `formtrack run` would refuse it, 2 when
    the file itself is invalid.
    """
    import json

    from .scenario import load_scenario
    from .wellposed import format_report

    sc = load_scenario(scenario, overrides)
    rep = sc.check(n_starts=starts, seed=seed)
    if as_json:
        click.echo(json.dumps(rep.to_dict(), indent=2, allow_nan=False, default=float))
    else:
        click.echo(format_report(rep))
    if rep.fatal:
        sys.exit(1)


@main.command()
@click.argument("result", type=click.Path(exists=True, dir_okay=True, path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="a .gif or .mp4")
@click.option("--fps", default=20, show_default=True)
@click.option("--frames", "max_frames", default=300, show_default=True, help="At most this many.")
@click.option("--trail", default=None, type=float, help="Trail length in seconds (default all).")
def animate(result: Path, out: Path, fps: int, max_frames: int, trail: float | None) -> None:
    """Animate a finished run (RESULT: a result.nc or the folder holding it)."""
    from .plotting import animate_trajectories
    from .results import load_result

    path = result / "result.nc" if result.is_dir() else result
    try:
        ds = load_result(path)
    except (OSError, ValueError) as exc:
        problem = f"cannot read a formtrack result ({exc})"
        raise ScenarioError("", problem, "pass the result.nc of a run", str(path)) from None
    done = animate_trajectories(ds, out, fps=fps, max_frames=max_frames, trail=trail)
    click.echo(f"wrote {done}")


@main.command("scenarios")
def list_scenarios() -> None:
    """List the bundled scenarios."""
    from .scenario import bundled_scenarios, load_scenario

    for name in bundled_scenarios():
        click.echo(f"{name:34s} {load_scenario(name).spec.description}")


@main.command()
@click.argument("name")
def show(name: str) -> None:
    """Print a bundled scenario's YAML (to copy and edit)."""
    from .scenario import _bundled_text, bundled_scenarios

    if name not in bundled_scenarios():
        raise ScenarioError(
            "", f"no bundled scenario {name!r}", f"use one of {bundled_scenarios()}"
        )
    click.echo(_bundled_text(name), nl=False)


@main.command()
@click.option("--quick", is_flag=True, help="Skip the 10^6-agent and 10^5-member cases.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Also write JSON.")
def bench(quick: bool, json_path: str | None) -> None:
    """Run the benchmark suite of issue 4 (minutes) and print targets, baselines, ratios."""
    from .bench import main as _bench

    sys.exit(_bench((["--quick"] if quick else []) + (["--json", json_path] if json_path else [])))


if __name__ == "__main__":  # pragma: no cover
    main()
