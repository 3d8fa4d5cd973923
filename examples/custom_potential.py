"""Run Simulation 1 with a user-defined potential and compare it with the paper's ARD.

python examples/custom_potential.py
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

import formtrack as ft


@dataclass(frozen=True)
class LogBarrier:
    """V = k (φ²/2 + d² (r/d − 1 − ln(r/d)))-like barrier: ∂V/∂φ = φ Γ with Γ = k (1 + d/r)."""

    gain: float = 1.0
    name: str = "log-barrier"
    avoids_collisions: bool = True

    def value(self, r, d):
        return self.gain * (0.5 * (r - d) ** 2 + d * (r - d) - d * d * np.log(r / d))

    def gamma(self, r, d):
        return self.gain * (1.0 + d / r)


def main() -> None:
    sc = ft.load_scenario("paper-simulation-1")
    for potential in (sc.system.potential, LogBarrier()):
        system = replace(sc.system, potential=potential)
        res = ft.simulate(system, sc.settings)
        s = res.summary
        print(
            f"{potential.name:12s} {s['status']:10s} max|φ|={s['final_max_abs_distance_error']:.2e}"
            f" tracking={s['final_tracking_error']:.2e} min r={s['min_interagent_distance']:.3f}"
        )


if __name__ == "__main__":
    main()
