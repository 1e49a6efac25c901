"""What the step allows: the fastest position policy that holds one heading for each step.

A learned agent holds one of ``n_headings`` headings for each step of ``dt``; the optimum
steers continuously. ``step_policy`` solves the sampled-data problem by semi-Lagrangian
value iteration on a node grid: every node flies each heading for one environment step (the
environment's own integrator), and V(r) = min over headings of (the step's time + V at
where it ends, bilinear), 0 in the target ball and never finite from a step that leaves
the domain or hits an obstacle. The feedback that picks the best heading at the true
position is then flown, in the environment and again with ``refinement`` times its
substeps; the finer flight's time is what this policy truly achieves.

The value iteration is ``apnjax.optimal.stochastic``'s chain at no noise
(``markov_chain.node_values``) run on the environment itself (its substeps and obstacles),
from above and with a step that leaves the domain never counting.

Where the field is smooth on the step's scale the step costs little (linear-I at dt = 0.1:
+0.12% over T*); in a rough field it can cost several per cent, and no policy that holds a
heading per step, a cell policy included, does better than about ``claimed``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks
from apnjax import env as environment
from apnjax.env import EnvParams
from apnjax.optimal import markov_chain

# A node grid of at most this many nodes by default (grf4-I's 160,801 took 76-93 s on a 2-core
# CPU at 60 headings and 13 substeps).
_DEFAULT_MAX_NODES = 250_000
# A gridded field's default node grid is at most this many of its node spacings (grf4-II's
# claim moved from +11.5% to +7.8% between 2.5 and 1.25).
_FIELD_NODES_PER_SPACING = 1.25
# The value of a node from which no flight arrives (larger than any episode's time).
_NEVER = 1e6


class StepPolicy(NamedTuple):
    """The sampled-data optimum on a node grid, and the flight of its feedback.

    Attributes:
        time: the arrival time of the feedback flown with ``refinement`` times the
            environment's substeps (inf if that flight does not arrive).
        claimed: the grid's value at the start (interpolated; an estimate, not a flight).
        arrived: whether the feedback's flight in the environment itself arrived.
        env_time: that flight's arrival time (inf if it did not arrive).
        actions: the environment flight's actions.
        values: (nx, ny) the time-to-go at every node (inf where no flight arrives).
        x: (nx,) node coordinates along x.
        y: (ny,) node coordinates along y.
        sweeps: value-iteration sweeps run.
        converged: whether the last sweep moved no value by more than ``tolerance``.
    """

    time: float
    claimed: float
    arrived: bool
    env_time: float
    actions: np.ndarray
    values: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sweeps: int
    converged: bool


def check_deterministic_steady(params: EnvParams, what: str) -> None:
    """What ``step_policy`` and ``cell_policy`` need of an environment.

    Raises:
        TypeError: ``params`` is not an ``EnvParams``.
        ValueError: continuous headings, noise, or an unsteady field.
    """
    if not isinstance(params, EnvParams):
        raise TypeError(f"params must be an apnjax EnvParams, got {type(params).__name__}")
    if params.continuous_headings:
        raise ValueError(f"{what} needs a finite heading set (n_headings), not continuous "
                         "headings")
    if params.stochastic:
        raise ValueError(f"{what} needs a deterministic environment "
                         "(translational_diffusion = rotational_diffusion = 0)")
    if not getattr(params.field, "steady", True):
        raise ValueError(f"{what} needs a steady field (its value depends on the position "
                         "only); got an unsteady one")


def default_spacing(params: EnvParams) -> float:
    """A quarter of the smaller cell side, and at most 1.25 node spacings of a gridded field,
    coarsened to at most 250,000 nodes."""
    x0, x1, y0, y1 = params.domain
    spacing = float(np.min(np.asarray(params.cell_size()))) / 4.0
    field_spacing = getattr(params.field, "spacing", None)
    if field_spacing is not None:
        spacing = min(spacing, _FIELD_NODES_PER_SPACING * float(np.min(field_spacing)))
    return max(spacing, math.sqrt((x1 - x0) * (y1 - y0) / _DEFAULT_MAX_NODES))


def _node_axes(params: EnvParams, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    x0, x1, y0, y1 = params.domain
    # The tolerance keeps a spacing given in float32 (0.025 as 0.0249999994) at its count.
    nx = max(2, math.ceil((x1 - x0) / spacing - 1e-4) + 1)
    ny = max(2, math.ceil((y1 - y0) / spacing - 1e-4) + 1)
    return np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)


def _every_heading(position, params: EnvParams):
    return jax.vmap(lambda a: markov_chain.one_step(position, a, params))(
        jnp.arange(params.n_headings))


def time_to_go(values: np.ndarray, x: np.ndarray, y: np.ndarray):
    """A time-to-go map on nodes as a function: ``to_go(position)`` (bilinear, jittable;
    a large finite number where no flight arrives)."""
    table = jnp.asarray(np.where(np.isfinite(values), values, _NEVER), jnp.float32)
    lower = jnp.asarray([x[0], y[0]], jnp.float32)
    spacing = jnp.asarray([x[1] - x[0], y[1] - y[0]], jnp.float32)
    return lambda position: markov_chain.interpolate(table, (position - lower) / spacing)


def feedback(values: np.ndarray, x: np.ndarray, y: np.ndarray, params: EnvParams):
    """The heading law of a time-to-go map: the heading whose one step ends best.

    Returns:
        ``policy(position) -> action`` (pure, jittable) for ``apnjax.env.fly_feedback``.
    """
    to_go = time_to_go(values, x, y)

    def policy(position):
        ends, times, arrived, dead = _every_heading(position, params)
        q = times + jnp.where(arrived, 0.0, to_go(ends))
        return jnp.argmin(jnp.where(dead, jnp.inf, q)).astype(jnp.int32)

    return policy


def _fly(values, x, y, params: EnvParams) -> environment.Trajectory:
    return jax.jit(lambda p: environment.fly_feedback(jax.random.key(0), p,
                                                      feedback(values, x, y, p)))(params)


def step_policy(params: EnvParams, spacing: float | None = None, refinement: int = 16,
                tolerance: float = 1e-4, max_sweeps: int | None = None) -> StepPolicy:
    """The fastest feedback that holds one of the environment's headings for each step.

    Args:
        params: a deterministic environment with discrete headings and a steady field (any
            field: analytic, gridded, GRF; obstacles are respected, a step into one is
            fatal like leaving the domain).
        spacing: the node grid's spacing (default ``default_spacing``: a quarter cell, at
            most 1.25 node spacings of a gridded field, at most 250,000 nodes). Halve it to
            see whether ``claimed`` has converged.
        refinement: the feedback is flown again with this many times the substeps.
        tolerance: value iteration stops when no finite value moves by more than this.
        max_sweeps: at most this many sweeps (default 4 x ``max_steps``).

    Returns:
        A ``StepPolicy``.

    Raises:
        TypeError: ``params`` is not an ``EnvParams``.
        ValueError: continuous headings, noise, an unsteady field, or a bad ``spacing``,
            ``refinement``, ``tolerance`` or ``max_sweeps``.
    """
    check_deterministic_steady(params, "step_policy")
    spacing = default_spacing(params) if spacing is None else spacing
    _checks.positive("spacing", spacing)
    _checks.integer_at_least("refinement", refinement, 1)
    _checks.positive("tolerance", tolerance)
    max_sweeps = 4 * params.max_steps if max_sweeps is None else max_sweeps
    _checks.integer_at_least("max_sweeps", max_sweeps, 1)

    x, y = _node_axes(params, float(spacing))
    solved = markov_chain.node_values(params, x, y, exit_time=_NEVER, max_time=_NEVER,
                                      tolerance=tolerance, max_iterations=max_sweeps,
                                      from_above=True)
    values = solved.values
    claimed = float(time_to_go(values, x, y)(jnp.asarray(params.start, jnp.float32)))

    flight = _fly(values, x, y, params)
    fine_flight = _fly(values, x, y, environment.finer_substeps(params, refinement))
    length = int(flight.length)
    return StepPolicy(
        time=float(fine_flight.arrival_time),
        claimed=claimed if claimed < _NEVER else math.inf,
        arrived=bool(flight.arrived), env_time=float(flight.arrival_time),
        actions=np.asarray(flight.actions[:length], dtype=np.int32),
        values=values, x=x, y=y, sweeps=solved.iterations,
        converged=solved.change <= tolerance,
    )


__all__ = ["StepPolicy", "step_policy"]
