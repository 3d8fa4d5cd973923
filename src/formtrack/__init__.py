"""formtrack: formation tracking control of heterogeneous multi-agent systems.

Simulates and analyses first-order (kinematic) and second-order (dynamic)
agents that hold a formation given by desired distances and signed areas
while a leader tracks a reference, after Hernández-Martínez et al.
(distance law, Theorem 2; distance–area law, Theorem 6).
"""

from __future__ import annotations

from . import plotting
from .agents import Agent, AgentSet
from .errors import FormtrackError, ScenarioError, SimulationError
from .formation import Formation, complete_edges
from .integrate import integrate
from .laws import FormationTrackingLaw, Gains, area_term, distance_term
from .potentials import (
    ARDPotential,
    DistancePotential,
    Potential,
    SquaredDistancePotential,
    make_potential,
)
from .references import Circle, FigureEight, Line, Point, Reference, Transformed, Waypoints
from .results import SimulationResult, load_result, save_result, summarize
from .scenario import Scenario, bundled_scenarios, load_scenario
from .simulate import SimulationSettings, simulate
from .system import FormationSystem

#: Fast paths (issue 4), imported on first use so that ``import formtrack`` does not
#: load numba: name → module.
_LAZY = {
    "CompiledSystem": "compiled",
    "compile_system": "compiled",
    "EnsembleInputs": "ensemble",
    "random_starts": "ensemble",
    "run_ensemble": "ensemble",
    "lattice_system": "lattice",
    "triangular_lattice": "lattice",
    "stream_simulation": "streaming",
}


def __getattr__(name: str):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'formtrack' has no attribute {name!r}")


try:
    from importlib.metadata import version as _version

    __version__ = _version("formtrack")
except Exception:  # pragma: no cover
    __version__ = "0+unknown"

__all__ = [
    "ARDPotential",
    "Agent",
    "AgentSet",
    "Circle",
    "CompiledSystem",
    "DistancePotential",
    "EnsembleInputs",
    "FigureEight",
    "Formation",
    "FormationSystem",
    "FormationTrackingLaw",
    "FormtrackError",
    "Gains",
    "Line",
    "Point",
    "Potential",
    "Reference",
    "Scenario",
    "ScenarioError",
    "SimulationError",
    "SimulationResult",
    "SimulationSettings",
    "SquaredDistancePotential",
    "Transformed",
    "Waypoints",
    "__version__",
    "area_term",
    "bundled_scenarios",
    "compile_system",
    "complete_edges",
    "distance_term",
    "integrate",
    "lattice_system",
    "load_result",
    "load_scenario",
    "make_potential",
    "plotting",
    "random_starts",
    "run_ensemble",
    "save_result",
    "simulate",
    "stream_simulation",
    "summarize",
    "triangular_lattice",
]
