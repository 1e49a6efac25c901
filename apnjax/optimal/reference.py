"""The optimum a learned path is judged against, chosen for an environment.

Linear and shear flows have exact Zermelo solutions (``apnjax.optimal.exact``); every other
field gets the certified optimum (``apnjax.optimal.certified``), the fastest flown path of
several methods.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from apnjax import fields
from apnjax.env import EnvParams
from apnjax.optimal.certification import certified
from apnjax.optimal.zermelo import exact

DEFAULT_HJ_GRIDS = (201,)


class Reference(NamedTuple):
    """The optimum a learned path is judged against.

    Attributes:
        method: ``"exact"`` (Zermelo, linear and shear flows) or ``"certified"`` (the best
            flown path of several methods, ``apnjax.optimal.certified``).
        time: the reference time T*: exact, or the certified path's flown time (a real
            trajectory's time, so an upper bound on the optimum).
        path: (n, 2) the optimal path (certified: the flown path).
        certified: exact, or a certified flight that arrives.
        flown_time: certified: the flown time (inf: no method's flight arrived); exact: nan.
        grids: certified: ((lattice spacing, flown time), ...) of the graph method, coarsest
            first; exact: ().
        note: how the reference was obtained and how far to trust it.
        converged: exact, or two independent methods' flights agree within 0.5%.
    """

    method: str
    time: float
    path: np.ndarray
    certified: bool
    flown_time: float
    grids: tuple
    note: str
    converged: bool = True


def has_closed_form(field) -> bool:
    """Whether ``apnjax.optimal.exact`` solves this field (a scalar linear or shear flow)."""
    return isinstance(field, (fields.LinearFlow, fields.ShearFlow)) and np.ndim(field.k) == 0


def convergence_text(reference: Reference) -> str:
    """The graph method's flown times per lattice spacing, e.g. "10.143, 9.935, 9.824"."""
    return ", ".join(f"{time:.3f}" for _, time in reference.grids)


def _certified_reference(env: EnvParams, hj_grid: int, prefix: str = "") -> Reference:
    solution = certified(env.field, env.domain, env.start, env.target,
                         radius=float(env.target_radius), v0=float(env.v0), hj_grid=hj_grid,
                         obstacles=env.obstacles)
    methods = "; ".join(f"{name} {claimed:.4f} / {flown:.4f}"
                        for name, (claimed, flown) in solution.methods.items())
    note = f"{prefix}certified by flight: {solution.time:.4f} ({solution.method or 'none'})"
    note += f"; claimed / flown per method: {methods}"
    if solution.convergence:
        spacings = ", ".join(f"{time:.4f} (h = {h:g})" for h, time in solution.convergence)
        note += f"; graph by lattice spacing: {spacings}"
    note += "; " + "; ".join(solution.notes)
    return Reference("certified", solution.time, solution.path, solution.reachable,
                     solution.time, solution.convergence, note, solution.converged)


def optimal_reference(env: EnvParams, *, hj_grids: Sequence[int] = DEFAULT_HJ_GRIDS) -> Reference:
    """The optimum for an environment's start and target ball.

    Linear and shear flows without obstacles use ``apnjax.optimal.exact``; every other case
    (obstacles routed round by ``certified``, other fields, and a shear case
    where ``exact`` reports that its scan missed every extremal) uses
    ``apnjax.optimal.certified``, the fastest flown path of a lattice graph, a path
    transcription and HJ (on the finest grid of ``hj_grids``).

    Args:
        env: the environment (its field, domain, start, target, target radius, v0 and
            obstacles).
        hj_grids: HJ nodes per side; the finest (last) is used by ``certified``.

    Returns:
        A ``Reference``.

    Raises:
        ValueError: empty ``hj_grids``.
    """
    if len(hj_grids) == 0:
        raise ValueError("hj_grids must name at least one grid")
    if has_closed_form(env.field) and not env.obstacles:
        try:
            solution = exact(env.field, env.start, env.target, v0=float(env.v0),
                             radius=float(env.target_radius))
        except RuntimeError as error:
            return _certified_reference(env, hj_grids[-1], prefix=f"exact failed ({error}); ")
        return Reference("exact", solution.time, solution.path, solution.reachable, math.nan,
                         (), "exact (Zermelo extremals)")
    return _certified_reference(env, hj_grids[-1])


__all__ = [
    "DEFAULT_HJ_GRIDS", "Reference", "convergence_text", "has_closed_form", "optimal_reference",
]
