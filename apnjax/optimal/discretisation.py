"""What the discretisation allows: a cell policy built from exact optima.

A learned agent sees only its grid cell and holds one of ``n_headings`` headings for each
step of ``dt``. How fast can any such policy be? ``cell_policy`` builds one from the exact
Zermelo solution: the first time the flight enters a cell, the exact optimum from the entry
point (to the target ball; in a shear flow to its centre) gives the heading, rounded to the
nearest of the environment's headings, and the cell keeps it from then on. Its flight, flown
again ``refinement`` times finer, takes a time that a cell policy truly achieves: an upper
bound on the fastest cell policy's time. What a learned path
loses beyond it is the learner's (and, with the paper's reward, the whole-step floor's), not
the discretisation's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks, fields
from apnjax import env as environment
from apnjax.env import EnvParams
from apnjax.optimal.reference import has_closed_form
from apnjax.optimal.zermelo import exact


class CellPolicy(NamedTuple):
    """A cell policy built from exact optima, and its flight.

    Attributes:
        time: the arrival time of its actions flown ``refinement`` times finer (inf if that
            flight does not arrive).
        optimum: the exact optimum T* from the environment's start to its ball.
        table: (n_cells,) the heading index of every cell the flight entered, -1 elsewhere.
        actions: (steps,) the flight's actions.
        arrived: whether the environment's own flight arrived.
    """

    time: float
    optimum: float
    table: np.ndarray
    actions: np.ndarray
    arrived: bool

    @property
    def relative_gap(self) -> float:
        """(time - T*) / T*."""
        return (self.time - self.optimum) / self.optimum


def _check(params: EnvParams) -> None:
    if not isinstance(params, EnvParams):
        raise TypeError(f"params must be an apnjax EnvParams, got {type(params).__name__}")
    if not has_closed_form(params.field):
        raise TypeError(
            "cell_policy needs a field with an exact optimum (a scalar LinearFlow or "
            f"ShearFlow); got {type(params.field).__name__}"
        )
    if params.continuous_headings:
        raise ValueError("cell_policy needs a finite heading set (n_headings), not "
                         "continuous headings")
    if params.stochastic:
        raise ValueError("cell_policy needs a deterministic environment "
                         "(translational_diffusion = rotational_diffusion = 0)")
    if params.obstacles:
        raise ValueError("cell_policy ignores obstacles (the exact optimum does not see "
                         "them); got an environment with obstacles")


def cell_policy(params: EnvParams, refinement: int = 16) -> CellPolicy:
    """Flies the cell policy that takes, in each cell it enters, the rounded initial heading
    of the exact optimum from the entry point (to the ball; in a shear flow to its centre).

    Args:
        params: a deterministic environment with discrete headings over a linear or shear
            flow, without obstacles (its cells are ``resolution``, whatever it observes).
        refinement: the actions are flown again with this many times the environment's
            substeps, as ``apnjax.evaluate`` re-flies a learned path.

    Returns:
        A ``CellPolicy``.

    Raises:
        TypeError: a field without an exact optimum.
        ValueError: continuous headings, noise, obstacles, or ``refinement`` < 1.
    """
    _check(params)
    _checks.integer_at_least("refinement", refinement, 1)

    # Any heading law gives a flown, hence achievable, time. Shear flows aim at the ball's
    # centre: their small balls need a slow search, and the centre measured as good there
    # (+0.07-0.10% on the shear presets); in the diverging linear flow aiming at the centre
    # cost linear-I 1.4% at its preset's step, and its balls are cheap.
    aim_radius = params.target_radius if isinstance(params.field, fields.LinearFlow) else 0.0

    def heading_from(point):
        return exact(params.field, point, params.target, v0=params.v0, radius=aim_radius,
                     samples=2)

    step = jax.jit(lambda state, action: environment.step(jax.random.key(0), state, action,
                                                          params))
    _, state = environment.reset(jax.random.key(0), params)
    table = np.full(params.n_cells, -1, dtype=np.int64)
    actions = []
    arrived = False
    for _ in range(params.max_steps):
        cell = int(environment.cell_index(state.position, params))
        if table[cell] < 0:
            solution = heading_from(np.asarray(state.position, dtype=np.float64))
            if not solution.reachable:  # no heading leads to the target from here
                break
            table[cell] = round(solution.initial_heading / (2 * np.pi / params.n_headings))
            table[cell] %= params.n_headings
        actions.append(int(table[cell]))
        _, state, _, terminated, truncated, info = step(state, jnp.int32(table[cell]))
        if bool(terminated | truncated):
            arrived = bool(info["arrived"])
            break
    actions = np.asarray(actions, dtype=np.int32)
    fine = environment.finer_substeps(params, refinement)
    again = environment.replay(fine, jnp.asarray(actions), len(actions))
    return CellPolicy(time=float(again.arrival_time),
                      optimum=float(exact(params.field, params.start, params.target,
                                          v0=params.v0, radius=params.target_radius).time),
                      table=table,
                      actions=actions, arrived=arrived)


__all__ = ["CellPolicy", "cell_policy"]
