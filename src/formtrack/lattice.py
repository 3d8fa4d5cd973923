"""Triangular lattices: large formations for benchmarks and swarm studies.

:func:`triangular_lattice` returns the target shape, its edges (about ``3n``)
and, on request, its triangles (about ``2n``, counter-clockwise, so every
desired signed area is positive); :func:`lattice_system` wraps one into a
ready-to-run :class:`~formtrack.system.FormationSystem` (mixed orders, a
leader on a circle, a seeded perturbation of the target as the start). Both
are vectorised: a 10⁶-agent lattice builds in about a second.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._typing import AgentVectors, EdgeIndex, TripletIndex
from .agents import AgentSet
from .errors import ScenarioError
from .formation import Formation
from .laws import FormationTrackingLaw, Gains
from .potentials import make_potential
from .references import Circle
from .system import FormationSystem

__all__ = ["Lattice", "lattice_system", "triangular_lattice"]


class Lattice(NamedTuple):
    """A triangular lattice: ``shape`` (n, 2), ``edges`` (E, 2), ``triplets`` (T, 3)."""

    shape: AgentVectors
    edges: EdgeIndex
    triplets: TripletIndex


def triangular_lattice(
    n: int, spacing: float = 1.0, with_areas: bool = False, width: int | None = None
) -> Lattice:
    """The first ``n`` points, row by row, of a triangular lattice of side ``spacing``.

    Rows are ``√3/2 · spacing`` apart, odd rows shifted by half a spacing;
    ``width`` (default ``⌈√n⌉``) points per row. Every agent is joined to its (up to six)
    neighbours at distance ``spacing``; with ``with_areas`` every unit
    triangle is listed once, counter-clockwise (``α* = √3/4 · spacing²``).

    Parameters
    ----------
    n : int
        Number of agents, ≥ 3.
    spacing : float
        Side of the unit triangles (length units).
    with_areas : bool
        Also return the triangles (else ``triplets`` has shape (0, 3)).
    width : int, optional
        Points per row (≥ 2).

    Examples
    --------
    >>> lat = triangular_lattice(100, with_areas=True)
    >>> lat.shape.shape, lat.edges.shape[1], lat.triplets.shape[1]
    ((100, 2), 2, 3)
    """
    n = int(n)
    if n < 3:
        raise ScenarioError("lattice.n", f"need at least 3 agents, got {n}")
    if not (math.isfinite(spacing) and spacing > 0):
        raise ScenarioError("lattice.spacing", f"must be a finite number > 0, got {spacing!r}")
    cols = int(width) if width else max(2, math.ceil(math.sqrt(n)))
    if cols < 2:
        raise ScenarioError("lattice.width", f"need at least 2 points per row, got {width!r}")
    idx = np.arange(n, dtype=np.intp)
    r, c = np.divmod(idx, cols)
    shape = np.stack([(c + 0.5 * (r % 2)) * spacing, r * (math.sqrt(3.0) / 2.0) * spacing], axis=1)

    def at(rr, cc):
        """Index of (row, col), −1 where there is no such point."""
        k = rr * cols + cc
        return np.where((cc >= 0) & (cc < cols) & (k < n), k, -1)

    right = at(r, c + 1)
    up_left = at(r + 1, c - 1 + (r % 2))
    up_right = at(r + 1, c + (r % 2))
    pairs = [np.stack([idx, nb], axis=1) for nb in (right, up_left, up_right)]
    edges = np.concatenate([p[p[:, 1] >= 0] for p in pairs])
    edges = edges[np.lexsort((edges[:, 1], edges[:, 0]))]
    if with_areas:
        up = np.stack([idx, right, up_right], axis=1)  # base on this row, apex above
        down = np.stack([idx, up_right, up_left], axis=1)  # apex on this row
        tri = np.concatenate([t[(t >= 0).all(axis=1)] for t in (up, down)])
        tri = tri[np.argsort(tri[:, 0], kind="stable")]
    else:
        tri = np.empty((0, 3), dtype=np.intp)
    return Lattice(shape, edges.astype(np.intp), tri.astype(np.intp))


def lattice_system(
    n: int,
    *,
    spacing: float = 1.0,
    with_areas: bool = False,
    perturbation: float = 0.1,
    seed: int = 0,
    shuffle: bool = False,
    potential: str = "ard",
) -> FormationSystem:
    """A heterogeneous formation-tracking system on a triangular lattice.

    Every other agent (in lattice order) is second-order; the agent nearest
    the centre is the (second-order) leader on the circle of eq. (57)
    (radius 10, period 160) moved to the lattice centre; gains are those of
    the paper's Simulation 1 (``ρ_p = ρ_d = 1``, ``ρ_m = 0.4``; with areas
    Theorem 6 with ``ρ_a = ρ_b = 0.5``). The start is the target shape plus a
    seeded Gaussian perturbation of ``perturbation · spacing``.

    Parameters
    ----------
    n : int
        Number of agents.
    spacing, with_areas
        As in :func:`triangular_lattice`.
    perturbation : float
        Standard deviation of the initial displacement, in spacings.
    seed : int
        Seed of the perturbation (and of the shuffle).
    shuffle : bool
        Label the agents in a random order (to test renumbering for
        locality); the model is the same up to relabelling.
    potential : str
        Built-in potential name.
    """
    lat = triangular_lattice(n, spacing, with_areas)
    rng = np.random.default_rng(seed)
    orders = np.where(np.arange(n) % 2 == 1, 2, 1)
    centre = lat.shape.mean(axis=0)
    lead = int(np.argmin(np.linalg.norm(lat.shape - centre, axis=1)))
    orders[lead] = 2
    start = lat.shape + perturbation * spacing * rng.normal(size=lat.shape.shape)
    edges, tri = lat.edges, lat.triplets
    if shuffle:
        perm = rng.permutation(n)  # old index → new label position
        inv = np.empty(n, dtype=np.intp)
        inv[perm] = np.arange(n)
        shape, start, orders = lat.shape[inv], start[inv], orders[inv]
        edges, tri, lead = perm[edges], perm[tri], int(perm[lead])
    else:
        shape = lat.shape
    agents = AgentSet.from_arrays(start, orders)
    formation = Formation.from_shape(shape, edges, tri)
    law = FormationTrackingLaw(
        Gains(rho_p=1.0, rho_d=1.0, rho_m=0.4, rho_a=0.5, rho_b=0.5),
        "distance-area" if with_areas else "distance",
    )
    ref = Circle(10.0, 160.0, (float(centre[0]), float(centre[1]) - 10.0))
    return FormationSystem(agents, formation, make_potential(potential), law, ref, agents.ids[lead])
