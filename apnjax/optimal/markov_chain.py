"""The optimum under noise: the policy of least expected arrival time of a Brownian swimmer.

The swimmer of ``apnjax.env`` picks a heading psi every ``decision_interval`` (the
environment's dt) and holds it while it moves as dr = (v0 n(psi) + f(r)) dt + sqrt(2 D_t) dW
and its orientation drifts with D_r. ``stochastic`` finds the feedback heading psi(r) that
minimises the expected arrival time E[tau] in the target ball, and that minimum from every
point, by dynamic programming on a Markov-chain approximation of the controlled diffusion
(Kushner and Dupuis, "Numerical Methods for Stochastic Control Problems in Continuous
Time", the chains built by interpolation; in PDE terms a semi-Lagrangian scheme):

* From every node r of a regular grid and every heading, the environment's own
  deterministic step (``apnjax.env.step``: RK4 substeps that resolve the field, arrival
  inside the step) gives where the swimmer is after one decision interval, or when it
  enters the ball.
* The step's noise moves its start over nine points around the node: the product of the
  three-point Gauss-Hermite rule for N(0, 2 D dt) along each axis (0 and +-sqrt(6 D dt)
  with weights 2/3, 1/6, 1/6: the diffusion's moments up to the fifth), so that whether a
  step enters the ball feels the noise; values between nodes are interpolated bilinearly
  (nonnegative weights: transition probabilities of a chain on the nodes).
* Value iteration T <- min_psi [dt + E T(next)] (a step that enters the ball costs its
  arrival time) runs from T = 0, vectorised over nodes and headings in one jitted
  ``lax.while_loop``, until no value moves by more than ``tolerance``.

As the node spacing goes to 0 the chain's optimum converges to that of the swimmer deciding
every ``decision_interval`` (the problem the environment poses a learner); with D = 0 it is
the deterministic one, which tends to the continuous optimum (``apnjax.optimal.exact``) as
the interval shrinks. The noise is applied at the step's start rather than integrated along
it (a first-order splitting), which neglects how the flow's gradient shears it within a
step.

The domain's edge is a wall that stops the swimmer where it meets it unless ``exit_time``
is given: then leaving the domain ends the run and costs that much time, like the
environment's boundary penalty (``boundary_penalty_multiplier * max_steps * dt`` in units
of time for the paper's reward of -0.1 a step of 0.1), and ``time`` is the expected cost
(``Flights.cost`` counts flown episodes the same way).

Rotational diffusion: over a decision interval the mean propulsion is v0 n(psi)
(1 - exp(-D_r dt)) / (D_r dt), and the orientation's wandering spreads the position by an
extra variance that the chain adds as an isotropic diffusion of the same mean square (an
approximation: the true spread is largest across the heading). ``fly`` measures how good
the chain's policy and time are in the true noisy environment.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks
from apnjax.fields import Field
from apnjax.optimal.hamilton_jacobi import _DIAGONALS, _domain_box, _grid_shape

# The ball must hold this many node spacings along its radius for the grid to resolve it.
MIN_NODES_PER_RADIUS = 3.0


class StochasticSolution(NamedTuple):
    """The optimum under noise for one start and target ball.

    Attributes:
        time: the least expected arrival time from the start (bilinear between nodes); with
            ``exit_time``, the expected cost including exits; inf if unreachable.
        policy: (nx, ny) the optimal heading psi (radians) at every node (nan in the ball).
        actions: (nx, ny) the index m of the optimal heading psi = 2 pi m / n_headings
            (-1 in the ball): the environment's action.
        arrival_times: (nx, ny) the least expected arrival time from every node (inf where
            the ball is out of reach within ``max_time``).
        x, y: (nx,), (ny,) node coordinates.
        iterations: value-iteration sweeps done.
        change: the largest change of a value in the last sweep.
        converged: whether that change is within ``tolerance``.
        diffusion: the isotropic diffusion coefficient of the chain (D_t plus the rotational
            part, see the module docstring).
        propulsion: the mean swimming speed over a decision interval (v0 without D_r).
    """

    time: float
    policy: np.ndarray
    actions: np.ndarray
    arrival_times: np.ndarray
    x: np.ndarray
    y: np.ndarray
    iterations: int
    change: float
    converged: bool
    diffusion: float
    propulsion: float


def rotational_effects(v0: float, rotational_diffusion: float,
                       decision_interval: float) -> tuple[float, float]:
    """(mean propulsion speed, equivalent isotropic diffusion) of a heading held for
    ``decision_interval`` while the orientation diffuses with ``rotational_diffusion``.

    The mean displacement over the interval is v0 (1 - e^{-D_r dt}) / D_r along the heading;
    the mean square displacement is 2 v0^2 (dt / D_r - (1 - e^{-D_r dt}) / D_r^2); the
    variance between them is spread as 4 D dt (two dimensions).
    """
    d_r, dt = float(rotational_diffusion), float(decision_interval)
    if d_r == 0.0:
        return float(v0), 0.0
    decay = -math.expm1(-d_r * dt)  # 1 - e^{-D_r dt}, accurate for small D_r dt
    mean = v0 * decay / d_r
    mean_square = 2.0 * v0**2 * (dt / d_r - decay / d_r**2)
    return mean / dt, max(mean_square - mean**2, 0.0) / (4.0 * dt)


class _Steps(NamedTuple):
    """The deterministic step of every heading from every node, (n_headings, nx, ny)."""

    end: jax.Array  # (..., 2) grid-index coordinates of the end point
    arrival: jax.Array  # the arrival time inside the step, inf if it does not arrive
    leaves: jax.Array  # whether the step leaves the domain


def one_step(position, action, params):
    """One deterministic environment step from ``position``: (where it ends, its duration,
    whether it entered the ball, whether it left the domain or hit an obstacle)."""
    from apnjax import env as environment

    state = environment.EnvState(position, jnp.int32(0), jnp.float32(0.0))
    _, after, _, terminated, _, info = environment.step(jax.random.key(0), state, action,
                                                         params)
    arrived = info["arrived"]
    return after.position, after.time, arrived, terminated & ~arrived


def _deterministic_steps(params, nodes: jax.Array, lower, spacing) -> _Steps:
    def one(position, action):
        end, duration, arrived, leaves = one_step(position, action, params)
        return (end - lower) / spacing, jnp.where(arrived, duration, jnp.inf), leaves

    over_nodes = jax.vmap(jax.vmap(one, in_axes=(0, None)), in_axes=(1, None), out_axes=1)
    return _Steps(*jax.lax.map(lambda a: over_nodes(nodes, a),
                               jnp.arange(params.n_headings)))


def interpolate(values, coordinates, outside_value=0.0, exits: bool = False):
    """Bilinear values at grid-index ``coordinates`` (..., 2); beyond the grid: the edge's
    value (a wall) or ``outside_value`` (exits)."""
    nx, ny = values.shape
    fx, fy = coordinates[..., 0], coordinates[..., 1]
    inside = (fx >= 0) & (fx <= nx - 1) & (fy >= 0) & (fy <= ny - 1)
    fx, fy = jnp.clip(fx, 0, nx - 1), jnp.clip(fy, 0, ny - 1)
    # A gather of the four corners: 15% faster a sweep than map_coordinates (grf4-I, 401^2).
    i = jnp.clip(jnp.floor(fx), 0, nx - 2).astype(jnp.int32)
    j = jnp.clip(jnp.floor(fy), 0, ny - 2).astype(jnp.int32)
    a, b = fx - i, fy - j
    interpolated = ((1 - a) * (1 - b) * values[i, j] + a * (1 - b) * values[i + 1, j]
                    + (1 - a) * b * values[i, j + 1] + a * b * values[i + 1, j + 1])
    return jnp.where(inside | (not exits), interpolated, outside_value)


@functools.partial(jax.jit, static_argnames=("exits", "max_iterations"))
def _value_iteration(steps: _Steps, in_ball, noise_offsets, noise_weights, dt, exit_time,
                     max_time, initial, tolerance, exits: bool, max_iterations: int):
    nx, ny = in_ball.shape
    grid_index = jnp.stack(jnp.meshgrid(jnp.arange(nx), jnp.arange(ny), indexing="ij"),
                           axis=-1).astype(jnp.float32)

    def sweep(values):
        def heading_value(step):
            # One step from every node: arrival inside it, an exit, or dt + T at its end.
            moved = dt + interpolate(values, step[0], exit_time, exits)
            if exits:
                moved = jnp.where(step[2], exit_time, moved)
            after = jnp.where(jnp.isfinite(step[1]), step[1], moved)
            if len(noise_offsets) == 1:  # no noise: the one point is the node itself
                return after
            # The step's noise moves its start: E over the noise points of that (so that
            # whether a step enters the ball feels the noise).
            return sum(weight * interpolate(after, grid_index + offset, exit_time, exits)
                       for offset, weight in zip(noise_offsets, noise_weights, strict=True))

        return jax.vmap(heading_value)(tuple(steps))

    def running(carry):
        _, change, iteration = carry
        return (change > tolerance) & (iteration < max_iterations)

    def body(carry):
        values, _, iteration = carry
        best = jnp.minimum(jnp.min(sweep(values), axis=0), max_time)
        new_values = jnp.where(in_ball, 0.0, best)
        return new_values, jnp.max(jnp.abs(new_values - values)), iteration + 1

    start = (jnp.full((nx, ny), initial, jnp.float32), jnp.float32(jnp.inf), jnp.int32(0))
    values, change, iterations = jax.lax.while_loop(running, body, start)
    # The policy: the best heading under the final values.
    return values, jnp.argmin(sweep(values), axis=0), change, iterations


class NodeValues(NamedTuple):
    """Value iteration's result on a node grid (see ``node_values``)."""

    values: np.ndarray  # (nx, ny) time-to-go, inf where it reached max_time
    actions: np.ndarray  # (nx, ny) the best heading's index at every node
    change: float  # the largest change of a value in the last sweep
    iterations: int  # sweeps done
    in_ball: np.ndarray  # (nx, ny) whether each node lies in the target ball (value 0)


def node_values(params, x: np.ndarray, y: np.ndarray, *, diffusion: float = 0.0,
                exit_time: float | None, max_time: float, tolerance: float,
                max_iterations: int, from_above: bool = False) -> NodeValues:
    """The least (expected) time-to-go on the nodes x by y of the environment ``params``
    whose heading is held for one step: its own deterministic step from every node and
    heading (its integrator, substeps and obstacles), the step's noise (``diffusion``)
    moving the step's start, and value iteration from 0 or, ``from_above``, from
    ``max_time`` (where a stalled heading must not count as progress). Arguments as for
    ``stochastic``; no checking here."""
    spacing = np.array([x[1] - x[0], y[1] - y[0]])
    nodes = np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    steps = _deterministic_steps(params, f32(nodes), f32([x[0], y[0]]), f32(spacing))
    in_ball = np.linalg.norm(nodes - np.asarray(params.target, float), axis=-1) \
        <= params.target_radius
    # Three-point Gauss-Hermite rule per axis for N(0, 2 D dt): 0 and +-sqrt(3) sigma with
    # weights 2/3, 1/6, 1/6 (exact to the fifth moment); their product over both axes.
    sigma = math.sqrt(2.0 * diffusion * params.dt)
    rule = ((0.0, 2.0 / 3.0), (math.sqrt(3.0) * sigma, 1.0 / 6.0),
            (-math.sqrt(3.0) * sigma, 1.0 / 6.0)) if diffusion > 0 else ((0.0, 1.0),)
    noise_offsets = tuple(f32([dx / spacing[0], dy / spacing[1]]) for dx, _ in rule
                          for dy, _ in rule)
    noise_weights = tuple(wx * wy for _, wx in rule for _, wy in rule)
    exits = exit_time is not None
    values, actions, change, iterations = _value_iteration(
        steps, jnp.asarray(in_ball), noise_offsets, noise_weights, f32(params.dt),
        f32(exit_time if exits else 0.0), f32(max_time),
        f32(max_time if from_above else 0.0), f32(tolerance), exits, int(max_iterations))
    values = np.asarray(values, dtype=np.float64)
    values[values >= max_time] = np.inf
    return NodeValues(values, np.asarray(actions), float(change), int(iterations), in_ball)


def _bilinear(values: np.ndarray, x: np.ndarray, y: np.ndarray, point) -> float:
    fx = float(np.clip((point[0] - x[0]) / (x[1] - x[0]), 0, len(x) - 1 - 1e-9))
    fy = float(np.clip((point[1] - y[0]) / (y[1] - y[0]), 0, len(y) - 1 - 1e-9))
    i, j = int(fx), int(fy)
    a, b = fx - i, fy - j
    corners = values[i:i + 2, j:j + 2]
    if not np.all(np.isfinite(corners)):
        return math.inf
    return float((1 - a) * (1 - b) * corners[0, 0] + a * (1 - b) * corners[1, 0]
                 + (1 - a) * b * corners[0, 1] + a * b * corners[1, 1])


def stochastic(
    field: Field,
    domain,
    start,
    target,
    *,
    radius: float,
    translational_diffusion: float = 0.0,
    rotational_diffusion: float = 0.0,
    decision_interval: float = 0.1,
    v0: float = 1.0,
    grid=201,
    n_headings: int = 60,
    exit_time: float | None = None,
    max_time: float | None = None,
    tolerance: float = 1e-5,
    max_iterations: int = 20_000,
) -> StochasticSolution:
    """The least expected arrival time under noise and the policy that achieves it.

    Args:
        field: the flow or force field f(r).
        domain: (x_min, x_max, y_min, y_max) covered by the grid.
        start: (x, y) start, inside the domain.
        target: (x, y) centre of the target ball, inside the domain.
        radius: the ball's radius (> 0; at least ``MIN_NODES_PER_RADIUS`` node spacings).
        translational_diffusion: D_t (>= 0).
        rotational_diffusion: D_r (>= 0).
        decision_interval: how long a heading is held (> 0; the environment's ``dt``).
        v0: swimming speed (> 0).
        grid: nodes per side, or (nx, ny) (>= 8 each).
        n_headings: the headings psi = 2 pi m / n_headings chosen from (the environment's).
        exit_time: None: the domain's edge is a wall; a time (> 0): leaving the domain ends
            the run at that cost.
        max_time: values are capped here and reported as inf (out of reach); default four
            domain diagonals at v0.
        tolerance: stop when no value changes by more than this in a sweep (> 0).
        max_iterations: the most sweeps (``converged`` says whether the tolerance was met).

    Returns:
        A ``StochasticSolution``.

    Raises:
        ValueError: bad domain/start/target/radius/grid/v0/diffusion/decision interval/exit
            time/tolerance, a grid too coarse for the ball, or a field that is NaN or inf on
            the grid.
    """
    from apnjax.env import EnvParams

    lower, upper = _domain_box(domain)
    _checks.point_in_box("start", start, lower, upper)
    _checks.point_in_box("target", target, lower, upper)
    _checks.target_radius("radius", radius)
    _checks.positive("v0", v0)
    _checks.non_negative("translational_diffusion", translational_diffusion)
    _checks.non_negative("rotational_diffusion", rotational_diffusion)
    _checks.positive("decision_interval", decision_interval)
    _checks.integer_at_least("n_headings", n_headings, 2)
    _checks.integer_at_least("max_iterations", max_iterations, 1)
    _checks.positive("tolerance", tolerance)
    if exit_time is not None:
        _checks.positive("exit_time", exit_time)
    if max_time is None:
        max_time = _DIAGONALS * float(np.linalg.norm(upper - lower)) / float(v0)
    _checks.positive("max_time", max_time)
    shape = _grid_shape(grid)
    x = np.linspace(lower[0], upper[0], shape[0])
    y = np.linspace(lower[1], upper[1], shape[1])
    spacing = np.array([x[1] - x[0], y[1] - y[0]])
    if radius < MIN_NODES_PER_RADIUS * spacing.max():
        need = [math.ceil(MIN_NODES_PER_RADIUS * (hi - lo) / radius) + 1
                for lo, hi in zip(lower, upper, strict=True)]
        raise ValueError(
            f"grid {shape} is too coarse for the ball: its node spacing {spacing.max():.3g} "
            f"leaves fewer than {MIN_NODES_PER_RADIUS:g} nodes along the radius {radius:g}; "
            f"use grid >= {tuple(need)}")
    speed, rotational = rotational_effects(v0, rotational_diffusion, decision_interval)
    diffusion = float(translational_diffusion) + rotational

    nodes = np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)
    flow = np.asarray(field(jnp.asarray(nodes, jnp.float32)))
    if not np.all(np.isfinite(flow)):
        bad = int(np.sum(~np.all(np.isfinite(flow), axis=-1)))
        raise ValueError(f"field must be finite on the grid; it is NaN or inf at {bad} node(s)")
    # The environment's deterministic step at the chain's mean propulsion (substeps that
    # resolve the field, arrival inside the step); cells and episode limit play no part.
    params = EnvParams(field=field, domain=tuple(float(v) for v in domain),
                       start=tuple(float(v) for v in start),
                       target=tuple(float(v) for v in target),
                       target_radius=float(radius), dt=float(decision_interval), v0=speed,
                       n_headings=n_headings, resolution=(2, 2), max_steps=2)
    solved = node_values(params, x, y, diffusion=diffusion, exit_time=exit_time,
                         max_time=max_time, tolerance=tolerance,
                         max_iterations=max_iterations)
    in_ball, actions = solved.in_ball, solved.actions
    headings = 2.0 * np.pi * np.arange(n_headings) / n_headings
    return StochasticSolution(
        time=_bilinear(solved.values, x, y, np.asarray(start, float)),
        policy=np.where(in_ball, np.nan, headings[actions]),
        actions=np.where(in_ball, -1, actions), arrival_times=solved.values, x=x, y=y,
        iterations=solved.iterations, change=solved.change,
        converged=solved.change <= tolerance, diffusion=diffusion, propulsion=speed,
    )


def node_actions(solution: StochasticSolution, positions: jax.Array) -> jax.Array:
    """The policy's action at the node nearest to each position (for flying it)."""
    x0, y0 = solution.x[0], solution.y[0]
    hx, hy = solution.x[1] - x0, solution.y[1] - y0
    nx, ny = solution.actions.shape
    i = jnp.clip(jnp.rint((positions[..., 0] - x0) / hx).astype(jnp.int32), 0, nx - 1)
    j = jnp.clip(jnp.rint((positions[..., 1] - y0) / hy).astype(jnp.int32), 0, ny - 1)
    # In the ball the episode has ended; any heading will do.
    return jnp.maximum(jnp.asarray(solution.actions)[i, j], 0)


class Flights(NamedTuple):
    """Monte-Carlo episodes of a policy in the noisy environment (see ``fly_policy``).

    Attributes:
        arrival_time: (episodes,) when each arrived (inf if it did not).
        left: (episodes,) whether it left the domain.
        end_time: (episodes,) when it ended (arrival, exit or the step limit).
    """

    arrival_time: np.ndarray
    left: np.ndarray
    end_time: np.ndarray

    @classmethod
    def of(cls, trajectories) -> Flights:
        """The flights of a batch of ``apnjax.env.Trajectory``."""
        return cls(np.asarray(trajectories.arrival_time), np.asarray(trajectories.left_domain),
                   np.asarray(trajectories.time))

    def cost(self, exit_time: float | None) -> np.ndarray:
        """Each episode's cost as ``stochastic`` counts it: its arrival time, or the time
        until it left plus ``exit_time`` (inf without one, and for a time-out)."""
        exit_cost = np.inf if exit_time is None else exit_time
        return np.where(np.isfinite(self.arrival_time), self.arrival_time,
                        np.where(self.left, self.end_time + exit_cost, np.inf))


def fly(solution: StochasticSolution, params, episodes: int = 2000, key: int = 0) -> Flights:
    """Flies the solution's policy in the noisy environment ``params`` (Monte Carlo): every
    step the swimmer takes the heading of the node nearest to it (``node_actions``).

    Args:
        solution: a ``StochasticSolution`` with the environment's ``n_headings``.
        params, episodes, key: as for ``fly_policy``.

    Returns:
        The ``Flights``.
    """
    _checks.discrete_headings("a stochastic solution's policy", params)
    if int(np.max(solution.actions)) >= params.n_headings:
        raise ValueError("the solution's headings do not match params.n_headings")
    return fly_policy(functools.partial(node_actions, solution), params, episodes, key)


def fly_policy(policy, params, episodes: int = 2000, key: int = 0) -> Flights:
    """Flies a feedback policy ``episodes`` times in the (noisy) environment ``params``:
    ``apnjax.env.fly_feedback`` vmapped over the episodes' keys (the environment's step,
    noise and arrival test, the heading held for ``params.dt``).

    Args:
        policy: a jittable function from a position (2,) to an action index.
        params: the ``apnjax.env.EnvParams`` (its diffusion coefficients, start, target).
        episodes: independent episodes (>= 1).
        key: integer seed.

    Returns:
        The ``Flights``.
    """
    from apnjax import env as environment

    _checks.integer_at_least("episodes", episodes, 1)
    keys = jax.random.split(jax.random.key(key), episodes)
    flown = jax.jit(jax.vmap(lambda k: environment.fly_feedback(k, params, policy)))(keys)
    return Flights.of(flown)


__all__ = ["MIN_NODES_PER_RADIUS", "Flights", "StochasticSolution", "fly", "fly_policy",
           "node_actions", "rotational_effects", "stochastic"]
