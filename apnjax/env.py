"""The navigation environment of the paper, gymnax-style and pure.

Continuous dynamics, discrete observation: the particle moves in continuous space under
dr/dt = v0 n(psi) + f(r, t), and the agent sees only the index of the grid cell that holds r
(the paper's observation; ``EnvParams.observation`` offers a vector of local senses instead,
``EnvParams.start_box`` random starts and ``EnvParams.target_box`` random targets).
Each step the agent picks one of ``n_headings`` headings psi = 2 pi m / n_headings (or, with
``n_headings=None``, any heading angle psi: continuous headings), keeps it for a time ``dt``
and receives ``reward_step``; reaching the target ball adds ``reward_goal`` and leaving the
domain or hitting an obstacle adds the boundary penalty
``boundary_penalty_multiplier * max_steps * reward_step`` (running out of steps adds
``timeout_penalty_multiplier`` times the same, 0 by default). An episode ends at the target,
outside the domain or at an obstacle (termination) or after ``max_steps`` steps
(truncation).

Arrival is detected inside a step, also when the path crosses the ball between two sub-steps,
and ``info["arrival_time"]`` gives its exact time.

``reset(key, params)`` and ``step(key, state, action, params)`` are pure and jittable;
``vmap`` them over agents. ``step`` does not reset: stepping a finished episode is the
caller's choice (``rollout`` masks it).
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks, dynamics
from apnjax import obstacles as obstacle_shapes
from apnjax._pytree import pytree_dataclass, static
from apnjax.fields import Field, GridField, GridSeries

Array = jax.Array


@pytree_dataclass
class EnvParams:
    """Physical and computational constants of one environment.

    Leaves (may be traced and vmapped, e.g. the field strength or dt in a sweep) are the
    field, the geometry, the time step and the rewards; static fields fix shapes and loop
    lengths. Values are checked when the object is made from concrete numbers.

    Attributes:
        field: the external field f(r) (see ``apnjax.fields``).
        domain: (x_min, x_max, y_min, y_max) of the box; leaving it ends the episode.
        start: (x, y) start position, inside the domain and outside the target ball.
        target: (x, y) centre of the target ball, inside the domain.
        target_radius: radius of the target ball (> 0).
        dt: duration of one step (> 0); the step size is v0 * dt.
        v0: self-propulsion speed (> 0).
        reward_step: reward R_t of every step (paper: -0.1).
        reward_goal: reward R_G added on reaching the target (paper: 10, 20 for GRF alpha 4).
        boundary_penalty_multiplier: the penalty for leaving the domain is this times
            max_steps * reward_step (paper: 1, and 2 for GRF alpha 4).
        timeout_penalty_multiplier: the penalty for running out of steps (truncation) is
            this times max_steps * reward_step (default 0: no penalty). The paper counts the
            step limit among its "exiting conditions" but states a penalty only for the
            boundary; 1 charges a time-out like leaving the domain.
        resolution: (nx, ny) grid cells of the observation (each >= 2).
        n_headings: number of headings the agent chooses from (>= 2; paper: 60), or None for
            continuous headings: the action is then the heading angle psi itself (float
            radians, any real number; ``heading_of`` is the identity).
        max_steps: steps before truncation (>= 1).
        integrator: ``"rk4"`` (default) or ``"euler"``.
        substeps: integrator steps per environment step (>= 1), or None (default) to choose
            them from the field: as many as ``apnjax.dynamics.resolving_substeps`` says
            resolve it (one for analytic fields; for gridded fields, one substep moves at
            most ``dynamics.NODES_PER_SUBSTEP`` node spacings at the top speed). Fewer than
            that on a gridded field warn: the flight then is another system's
            (``integration_error`` measures how far off).
        charge_partial_step: if true, the step that reaches the target costs reward_step times
            the fraction of it actually used, so the return measures the continuous travel
            time; the paper charges the whole step (false).
        translational_diffusion: D_t >= 0, or None (default: no noise). With noise the
            automatic substeps are at least ``NOISY_SUBSTEPS``. The position gets
            sqrt(2 D_t) dW: per substep of length h a Gaussian kick of variance 2 D_t h in
            each coordinate (Euler-Maruyama; strong order 1, the noise being additive).
        rotational_diffusion: D_r >= 0, or None (default). The chosen heading psi is the
            orientation at the step's start; it then diffuses, d theta = sqrt(2 D_r) dW,
            held constant within each substep, until the next decision. Either D given
            (even 0) draws the noise from the step's key; D = 0 flies exactly the
            deterministic step.
        obstacles: a tuple of ``apnjax.obstacles`` (default: none). Entering one ends the
            episode like leaving the domain (the same penalty; ``info["hit_obstacle"]``
            says which it was); the collision is found on each substep's chord, and the
            particle stops where the chord meets the obstacle. The start and the target's
            centre must lie outside every obstacle.
        observation: what the agent sees (static). ``("cell",)`` (default, the paper's):
            the integer index of its grid cell. Otherwise a float vector of the named
            senses, in this order of ``OBSERVATIONS``: ``"position"`` (r scaled to
            [-1, 1] over the domain), ``"flow"`` (f(r, t) / v0), ``"flow_gradient"``
            (the 4 entries of the Jacobian df/dr times the cell size / v0: the flow's change
            across a cell), ``"target"`` (target - r over the domain's diagonal) and
            ``"time"`` (t / (max_steps dt)). ``observation_size`` gives its length.
        start_box: (x_min, x_max, y_min, y_max) or None (default). With a box every episode
            starts at a point drawn uniformly from it (from the reset's key; outside the
            target ball and obstacles, else at ``start``), so that a policy learns to
            navigate from anywhere; ``start`` stays the evaluation's start.
        target_box: (x_min, x_max, y_min, y_max) or None (default). With a box every episode
            draws its own target centre uniformly from it (from the reset's key; its ball
            clear of every obstacle and the start outside it, else at ``target``) and
            carries it in ``EnvState.target``; the agent must then sense it (``"target"``
            in ``observation``). ``target`` stays the evaluation's target.
    """

    field: Field
    domain: Any
    start: Any
    target: Any
    target_radius: Any
    dt: Any
    v0: Any = 1.0
    reward_step: Any = -0.1
    reward_goal: Any = 10.0
    boundary_penalty_multiplier: Any = 1.0
    timeout_penalty_multiplier: Any = 0.0
    resolution: tuple[int, int] = static(default=(53, 53))
    n_headings: int | None = static(default=60)
    max_steps: int = static(default=200)
    integrator: str = static(default="rk4")
    substeps: int | None = static(default=None)
    charge_partial_step: bool = static(default=False)
    translational_diffusion: Any = None
    rotational_diffusion: Any = None
    obstacles: Any = ()
    observation: tuple[str, ...] = static(default=("cell",))
    start_box: Any = None
    target_box: Any = None

    @property
    def sees_cell(self) -> bool:
        """Whether the observation is the cell index (the paper's), not a sense vector."""
        return self.observation == ("cell",)

    @property
    def observation_size(self) -> int:
        """The length of the sense vector (1 for the cell index, a scalar)."""
        if self.sees_cell:
            return 1
        return sum(_SENSE_SIZES[name] for name in self.observation)

    @property
    def continuous_headings(self) -> bool:
        """Whether the action is a heading angle (``n_headings=None``), not an index."""
        return self.n_headings is None

    @property
    def action_dtype(self):
        """The dtype of an action: int32 heading indices, or float32 angles."""
        return jnp.float32 if self.continuous_headings else jnp.int32

    @property
    def stochastic(self) -> bool:
        """Whether the steps draw noise (a diffusion coefficient is given): static."""
        return self.translational_diffusion is not None or self.rotational_diffusion is not None

    def __post_init__(self):
        if not isinstance(self.resolution, tuple) or len(self.resolution) != 2:
            raise ValueError(f"resolution must be a tuple (nx, ny), got {self.resolution!r}")
        _checks.integer_at_least("resolution[0] (nx)", self.resolution[0], 2)
        _checks.integer_at_least("resolution[1] (ny)", self.resolution[1], 2)
        if self.n_headings is not None:
            _checks.integer_at_least("n_headings", self.n_headings, 2)
        _checks.integer_at_least("max_steps", self.max_steps, 1)
        object.__setattr__(self, "obstacles", obstacle_shapes.check(self.obstacles))
        _check_observation(self.observation)
        if self.target_box is not None and "target" not in self.observation:
            raise ValueError("target_box draws a target per episode, which the agent must sense: "
                             f"add 'target' to observation (got {self.observation!r})")
        if self.substeps is None:
            substeps = self._resolving_substeps(required=True)
            if self.stochastic:
                substeps = max(substeps, NOISY_SUBSTEPS)
            object.__setattr__(self, "substeps", substeps)
        _checks.integer_at_least("substeps", self.substeps, 1)
        _checks.one_of("integrator", self.integrator, dynamics.INTEGRATORS)
        _checks.positive("dt", self.dt)
        _checks.positive("v0", self.v0)
        _checks.target_radius("target_radius", self.target_radius)
        for name in ("reward_step", "reward_goal", "boundary_penalty_multiplier",
                     "timeout_penalty_multiplier"):
            _checks.finite(name, getattr(self, name))
        for name in ("translational_diffusion", "rotational_diffusion"):
            _checks.non_negative(name, getattr(self, name))  # None (no noise) passes
        domain = [_checks.concrete(v) for v in self.domain] if len(self.domain) == 4 else None
        if domain is None:
            raise ValueError(f"domain must be (x_min, x_max, y_min, y_max), got {self.domain!r}")
        if all(v is not None for v in domain):
            x_min, x_max, y_min, y_max = (float(v) for v in domain)
            if not (np.isfinite([x_min, x_max, y_min, y_max]).all()
                    and x_max > x_min and y_max > y_min):
                raise ValueError(
                    "domain must be finite (x_min, x_max, y_min, y_max) with x_max > x_min and "
                    f"y_max > y_min, got {self.domain!r}"
                )
            lower, upper = np.array([x_min, y_min]), np.array([x_max, y_max])
            _checks.point_in_box("start", self.start, lower, upper)
            _checks.point_in_box("target", self.target, lower, upper)
            obstacle_shapes.check_outside("start", self.start, self.obstacles)
            for name in ("start_box", "target_box"):
                if getattr(self, name) is not None:
                    _check_box(name, getattr(self, name), lower, upper)
            obstacle_shapes.check_outside("target", self.target, self.obstacles)
            start, target = _checks.concrete(self.start), _checks.concrete(self.target)
            radius = _checks.concrete(self.target_radius)
            if start is not None and target is not None and radius is not None:
                if np.hypot(*(start - target)) <= radius:
                    raise ValueError(
                        f"start {tuple(start)} lies inside the target ball (radius {radius:g} "
                        f"around {tuple(target)}): it must lie outside"
                    )

        self._check_time_range()
        resolving = self._resolving_substeps(required=False)
        if resolving is not None and self.substeps < resolving and self.integrator == "rk4":
            warnings.warn(
                f"substeps={self.substeps} does not resolve this field: it needs {resolving} "
                f"(one substep may move {self._moves_per_substep():.1f} node spacings; from about "
                f"5 the flight ends O(0.1-10) away from the true path after 200 steps). Use "
                "substeps=None to choose them automatically, or measure the error with "
                "apnjax.env.integration_error(params).",
                UnresolvedFieldWarning,
                stacklevel=3,
            )

    def _check_time_range(self) -> None:
        """An unsteady field known for a limited time (a snapshot series) must cover the
        whole episode, [0, max_steps * dt]."""
        window, dt = self.field.time_range(), _checks.concrete(self.dt)
        if window is None or dt is None:
            return
        horizon = self.max_steps * float(np.max(dt))
        if window[0] > 0.0 or window[1] < horizon:
            raise ValueError(
                f"the field is known for t in [{window[0]:g}, {window[1]:g}] but an episode "
                f"runs over [0, max_steps * dt] = [0, {horizon:g}]: give snapshots over the "
                "whole episode, or fewer max_steps"
            )

    def _resolving_substeps(self, required: bool) -> int | None:
        """``dynamics.resolving_substeps`` of this field and step (None if not concrete)."""
        dt, v0 = _checks.concrete(self.dt), _checks.concrete(self.v0)
        concrete = dt is not None and v0 is not None and (
            self.field.resolution() is not None or _is_smooth(self.field)
        )
        if not concrete:
            if required:
                raise ValueError(
                    "substeps=None (automatic) needs a concrete field, dt and v0; inside a "
                    "traced function give substeps explicitly"
                )
            return None
        _checks.positive("dt", dt)
        _checks.positive("v0", v0)
        return dynamics.resolving_substeps(self.field, np.max(dt), np.min(v0))

    def _moves_per_substep(self) -> float:
        dt, v0 = np.max(_checks.concrete(self.dt)), np.min(_checks.concrete(self.v0))
        return dynamics.substep_move(self.field, dt / self.substeps, v0)

    @property
    def n_cells(self) -> int:
        """The number of observation cells nx * ny."""
        return self.resolution[0] * self.resolution[1]

    @property
    def boundary_penalty(self):
        """The reward added on leaving the domain: multiplier * max_steps * reward_step."""
        return self.boundary_penalty_multiplier * self.max_steps * self.reward_step

    @property
    def timeout_penalty(self):
        """The reward added on running out of steps: multiplier * max_steps * reward_step."""
        return self.timeout_penalty_multiplier * self.max_steps * self.reward_step

    def cell_size(self) -> Array:
        """The (width, height) of one observation cell."""
        x_min, x_max, y_min, y_max = self.domain
        nx, ny = self.resolution
        return jnp.array([(x_max - x_min) / nx, (y_max - y_min) / ny])


# Automatic substeps of a noisy step, at least. Arrival is detected on each substep's curve
# between its two ends, so a Brownian path that dips into the ball between them is missed, and the
# orientation only diffuses from the second substep on. Measured (benchmarks/noise_arrival.py,
# still fluid, aim-at-target policy, dt = 0.1, 4,000 episodes): the mean arrival time at 1 / 4
# / 16 substeps lies +1.0% / +0.44% / +0.21% above 64 substeps with D_t = 0.05, and 1 substep
# arrives 0.4% early with D_r = 0.1 (its orientation never diffuses); from 2 substeps on the
# D_r bias is within the Monte-Carlo error (0.09%).
NOISY_SUBSTEPS = 16


class UnresolvedFieldWarning(UserWarning):
    """Raised when an environment integrates a gridded field in steps too long for it."""


def _is_smooth(field: Field) -> bool:
    """Whether ``field`` is analytic (no grid) and its substeps need no concrete values."""
    return not isinstance(field, (GridField, GridSeries))


class EnvState(NamedTuple):
    """The state of one particle.

    Attributes:
        position: r, shape (2,); at arrival, the point where the path entered the target ball.
        step: number of steps taken (int32).
        time: elapsed continuous time; at arrival, the exact arrival time.
        target: the episode's target centre (2,) where it is not ``params.target`` (drawn
            from ``params.target_box``, or given to an evaluation flight); None (no leaf)
            otherwise, so fixed-target environments carry nothing extra.
    """

    position: Array
    step: Array
    time: Array
    target: Array | None = None


def episode_target(state: EnvState, params: EnvParams) -> Array:
    """The centre of the ball ``state``'s episode is heading for (float32 (2,))."""
    if state.target is not None:
        return state.target
    return jnp.asarray(params.target, dtype=jnp.float32)


OBSERVATIONS = ("cell", "position", "flow", "flow_gradient", "target", "time")
_SENSE_SIZES = {"position": 2, "flow": 2, "flow_gradient": 4, "target": 2, "time": 1}
# Random starts and targets are drawn this many times; the first outside the target and the
# obstacles is taken (else the fixed one).
_BOX_DRAWS = 16


def _check_observation(observation) -> None:
    if not isinstance(observation, tuple) or not observation:
        raise ValueError(f"observation must be a non-empty tuple of names from {OBSERVATIONS}, "
                         f"got {observation!r}")
    for name in observation:
        _checks.one_of("observation", name, OBSERVATIONS)
    if "cell" in observation and len(observation) > 1:
        raise ValueError("observation 'cell' (the cell index) stands alone; for a vector of "
                         f"senses choose from {OBSERVATIONS[1:]}, got {observation!r}")
    if len(set(observation)) != len(observation):
        raise ValueError(f"observation names a sense twice: {observation!r}")
    order = [OBSERVATIONS.index(name) for name in observation]
    if order != sorted(order):
        raise ValueError(f"observation must list its senses in the order {OBSERVATIONS[1:]}, "
                         f"got {observation!r}")


def _check_box(name, box, lower, upper) -> None:
    values = np.asarray(box, dtype=np.float64)
    if values.shape != (4,) or not np.all(np.isfinite(values)):
        raise ValueError(f"{name} must be (x_min, x_max, y_min, y_max), got {box!r}")
    if not (values[1] > values[0] and values[3] > values[2]):
        raise ValueError(f"{name} must have x_max > x_min and y_max > y_min, got {box!r}")
    if np.any(values[[0, 2]] < lower) or np.any(values[[1, 3]] > upper):
        raise ValueError(f"{name} {tuple(values)} must lie inside the domain "
                         f"{(lower[0], upper[0], lower[1], upper[1])}")


def observe(state: EnvState, params: EnvParams) -> Array:
    """What the agent sees in ``state`` (see ``EnvParams.observation``).

    Returns:
        The cell index (int32 scalar) for ``("cell",)``, else the float32 sense vector of
        length ``params.observation_size``.
    """
    if params.sees_cell:
        return cell_index(state.position, params)
    lower = jnp.array([params.domain[0], params.domain[2]], dtype=jnp.float32)
    upper = jnp.array([params.domain[1], params.domain[3]], dtype=jnp.float32)
    r = state.position
    senses = []
    for name in params.observation:
        if name == "position":
            senses.append(2.0 * (r - lower) / (upper - lower) - 1.0)
        elif name == "flow":
            senses.append(dynamics.drift(params.field, r, state.time) / params.v0)
        elif name == "flow_gradient":
            jacobian = jax.jacfwd(lambda q: dynamics.drift(params.field, q, state.time))(r)
            senses.append((jacobian * params.cell_size()[None, :]).reshape(4) / params.v0)
        elif name == "target":
            senses.append((episode_target(state, params) - r) / jnp.linalg.norm(upper - lower))
        else:  # time
            senses.append(jnp.reshape(state.time / (params.max_steps * params.dt), (1,)))
    return jnp.concatenate(senses).astype(jnp.float32)


def observation_example(params: EnvParams) -> Array:
    """A zero observation of the right shape and dtype (to initialise networks)."""
    if params.sees_cell:
        return jnp.zeros((), jnp.int32)
    return jnp.zeros((params.observation_size,), jnp.float32)


def cell_index(position: Array, params: EnvParams) -> Array:
    """The observation: index i_x * ny + i_y of the cell holding ``position`` (int32).

    Positions outside the domain map to the nearest edge cell.
    """
    nx, ny = params.resolution
    lower = jnp.array([params.domain[0], params.domain[2]])
    cell = jnp.floor((position - lower) / params.cell_size()).astype(jnp.int32)
    ix = jnp.clip(cell[..., 0], 0, nx - 1)
    iy = jnp.clip(cell[..., 1], 0, ny - 1)
    return ix * ny + iy


def cell_centers(params: EnvParams) -> Array:
    """The centres of all cells, shape (nx * ny, 2), in observation order."""
    nx, ny = params.resolution
    size = params.cell_size()
    x = params.domain[0] + (jnp.arange(nx) + 0.5) * size[0]
    y = params.domain[2] + (jnp.arange(ny) + 0.5) * size[1]
    grid_x, grid_y = jnp.meshgrid(x, y, indexing="ij")
    return jnp.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)


def one_hot_image(obs: Array, params: EnvParams) -> Array:
    """The gridworld image the paper feeds to its networks: shape (nx, ny), 1 at the cell."""
    nx, ny = params.resolution
    return jax.nn.one_hot(obs, nx * ny, dtype=jnp.float32).reshape(*jnp.shape(obs), nx, ny)


def heading_of(action: Array, params: EnvParams) -> Array:
    """The heading angle psi = 2 pi m / n_headings of action m (with continuous headings the
    action is the angle)."""
    if params.continuous_headings:
        return jnp.asarray(action, jnp.float32)
    return 2.0 * jnp.pi * action / params.n_headings


def reset(key: Array, params: EnvParams) -> tuple[Array, EnvState]:
    """Starts an episode at ``params.start`` (or at a random point of ``params.start_box``)
    for the target ``params.target`` (or a random one of ``params.target_box``).

    Args:
        key: PRNG key (read only with a ``start_box`` or a ``target_box``; it keeps the
            gymnax signature).
        params: the environment.

    Returns:
        (obs, state): the observation (``observe``) and the initial state.
    """
    start = jnp.asarray(params.start, dtype=jnp.float32)
    target = jnp.asarray(params.target, dtype=jnp.float32)
    drawn_target = None
    if params.target_box is not None:
        # A drawn target must leave the fixed start outside its ball; a drawn start is kept
        # clear of the drawn target below.
        fixed_start = None if params.start_box is not None else start
        drawn_target, _ = _draw_point(jax.random.fold_in(key, 1), params.target_box, params,
                                      target, clearance=params.target_radius,
                                      avoid=fixed_start)
        target = drawn_target
    position = start
    if params.start_box is not None:
        position, found = _draw_point(key, params.start_box, params, start, clearance=0.0,
                                      avoid=target)
        if drawn_target is not None:
            # Where no drawn start cleared the drawn target, the fixed pair is the episode.
            fell_back = ~found & (jnp.linalg.norm(start - drawn_target) <= params.target_radius)
            drawn_target = jnp.where(fell_back, jnp.asarray(params.target, jnp.float32),
                                     drawn_target)
    state = EnvState(position=position, step=jnp.int32(0), time=jnp.float32(0.0),
                     target=drawn_target)
    return observe(state, params), state


def _draw_point(key: Array, box, params: EnvParams, fallback: Array, clearance,
                avoid: Array | None) -> tuple[Array, Array]:
    """The first of ``_BOX_DRAWS`` uniform points of ``box`` that lies ``clearance`` clear
    of every obstacle and more than a target radius from ``avoid``, else ``fallback``; and
    whether one did."""
    box = jnp.asarray(box, dtype=jnp.float32)
    lower, upper = box[jnp.array([0, 2])], box[jnp.array([1, 3])]
    points = lower + jax.random.uniform(key, (_BOX_DRAWS, 2)) * (upper - lower)
    free = jnp.ones(_BOX_DRAWS, bool)
    if avoid is not None:
        free &= jnp.linalg.norm(points - avoid, axis=-1) > params.target_radius
    if params.obstacles:
        free &= obstacle_shapes.signed_distance(params.obstacles, points) > clearance
    first = jnp.argmax(free)
    return jnp.where(free[first], points[first], fallback), free[first]


def _outside(position: Array, params: EnvParams) -> Array:
    x_min, x_max, y_min, y_max = params.domain
    x, y = position[0], position[1]
    return (x < x_min) | (x > x_max) | (y < y_min) | (y > y_max)


def _exit_point(inside: Array, outside: Array, params: EnvParams) -> Array:
    """Where the chord from a point inside the domain to one outside crosses its boundary."""
    lower = jnp.array([params.domain[0], params.domain[2]])
    upper = jnp.array([params.domain[1], params.domain[3]])
    chord = outside - inside
    safe = jnp.where(chord == 0, 1.0, chord)
    bound = jnp.where(chord > 0, upper, lower)
    fractions = jnp.where(chord == 0, jnp.inf, (bound - inside) / safe)
    return inside + jnp.clip(jnp.min(fractions), 0.0, 1.0) * chord


def auto_reset(done: Array, fresh, running):
    """Auto-reset: per agent, the ``fresh`` episode where ``done``, else the ``running`` one.

    Args:
        done: (batch...) bools, e.g. ``terminated | truncated`` of a vmapped ``step``.
        fresh, running: pytrees with the same leading batch axes, e.g. ``(obs, state)`` of a
            ``reset`` and of the ``step``.
    """
    def choose(new, old):
        return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - done.ndim)), new, old)

    return jax.tree.map(choose, fresh, running)


def step(key: Array, state: EnvState, action: Array, params: EnvParams):
    """Moves the particle for one step at the heading of ``action``.

    Args:
        key: PRNG key of the step's noise (``stochastic`` params; unused otherwise, as in
            gymnax's signature). Give every agent its own.
        state: the current state (of an episode that has not ended).
        action: integer heading index m in [0, n_headings), or the heading angle in radians
            with continuous headings (``n_headings=None``).
        params: the environment.

    Returns:
        (obs, state, reward, terminated, truncated, info) where ``terminated`` is true at the
        target, outside the domain or at an obstacle, ``truncated`` is true when
        ``max_steps`` is reached without termination, and ``info`` holds ``arrived``,
        ``left_domain`` (true also on hitting an obstacle) and ``hit_obstacle`` (bools) and
        ``arrival_time`` (the exact time the target ball was entered, inf if it was not).
    """
    psi = heading_of(action, params)
    h = params.dt / params.substeps
    target = episode_target(state, params)
    if params.stochastic:
        def kick(diffusion):
            return jnp.sqrt(2.0 * h * (0.0 if diffusion is None else diffusion))

        kick_t, kick_r = kick(params.translational_diffusion), kick(params.rotational_diffusion)

    psi = jnp.asarray(psi, dtype=jnp.float32)
    heading = dynamics.heading(psi)  # deterministic steps hold it for every substep

    def substep(carry, index):
        position, velocity, arrived, left, crashed, fraction, theta = carry
        done = arrived | left
        time = state.time + index * h  # read by unsteady fields only
        if params.stochastic:
            # The orientation moved: the velocity here is not the last end's.
            direction = dynamics.heading(theta)
            velocity = dynamics.velocity(params.field, position, direction, params.v0, time)
            drift_end = dynamics.integrator(params.integrator)(
                params.field, position, direction, params.v0, h, velocity, time)
            next_velocity = dynamics.velocity(params.field, drift_end, direction, params.v0,
                                              time + h)
            noise = jax.random.normal(jax.random.fold_in(key, index), (3,))
            next_position = drift_end + kick_t * noise[:2]
            # Arrival is judged on the Hermite curve through the substep's (noisy) ends, the
            # chord for Euler: with D_t = 0 exactly the deterministic test.
            hit, hit_fraction, entry = dynamics.first_entry(
                position, next_position, target, params.target_radius,
                (velocity, next_velocity) if params.integrator == "rk4" else None, h)
            theta = theta + kick_r * noise[2]
        else:
            # The end velocity serves twice: for the in-step arrival and as the next k1.
            next_position, next_velocity, hit, hit_fraction, entry = dynamics.move_into_ball(
                params.field, position, heading, params.v0, h, target, params.target_radius,
                velocity, params.integrator, time)
        hit = hit & ~done
        if params.obstacles:
            # Whichever the chord meets first, the target ball or an obstacle, ends the path.
            blocked, block_fraction = obstacle_shapes.first_entry(
                params.obstacles, position, next_position)
            blocked = blocked & ~done & ~(hit & (hit_fraction <= block_fraction))
            hit = hit & ~blocked
            stop = position + block_fraction * (next_position - position)
            next_position = jnp.where(blocked, stop, next_position)
        else:
            blocked = jnp.bool_(False)
        exits = ~done & ~hit & ~blocked & _outside(next_position, params)
        # Where the path leaves, it ends on the boundary (not wherever the substep overshot).
        next_position = jnp.where(exits, _exit_point(position, next_position, params),
                                  next_position)
        position = jnp.where(done, position, jnp.where(hit, entry, next_position))
        fraction = jnp.where(hit, (index + hit_fraction) / params.substeps, fraction)
        return (position, next_velocity, arrived | hit, left | exits | blocked,
                crashed | blocked, fraction, theta), None

    velocity = dynamics.velocity(params.field, state.position, heading, params.v0, state.time)
    initial = (state.position, velocity, jnp.bool_(False), jnp.bool_(False), jnp.bool_(False),
               jnp.float32(1.0), psi)
    (position, _, arrived, left, crashed, fraction, orientation), _ = jax.lax.scan(
        substep, initial, jnp.arange(params.substeps)
    )
    used = jnp.where(arrived, fraction, 1.0)
    next_state = EnvState(
        position=position, step=state.step + 1, time=state.time + used * params.dt,
        target=state.target,
    )
    step_cost = params.reward_step * (used if params.charge_partial_step else 1.0)
    terminated = arrived | left
    truncated = ~terminated & (next_state.step >= params.max_steps)
    reward = (
        step_cost
        + jnp.where(arrived, params.reward_goal, 0.0)
        + jnp.where(left, params.boundary_penalty, 0.0)
        + jnp.where(truncated, params.timeout_penalty, 0.0)
    )
    info = {
        "arrived": arrived,
        "left_domain": left,  # the domain, or the free space (an obstacle was hit)
        "hit_obstacle": crashed,
        "arrival_time": jnp.where(arrived, next_state.time, jnp.inf),
        "orientation": orientation,  # at the step's end: psi without rotational noise
    }
    return observe(next_state, params), next_state, reward, terminated, truncated, info


class Trajectory(NamedTuple):
    """One masked episode of at most ``max_steps`` steps.

    Attributes:
        positions: (max_steps + 1, 2) positions after 0, 1, ... steps, held at the final one.
        actions: (max_steps,) actions taken (0 after the end).
        rewards: (max_steps,) rewards (0 after the end).
        live: (max_steps,) whether each step belonged to the episode.
        length: number of steps taken.
        arrived: whether the target was reached.
        left_domain: whether the particle left the domain (or hit an obstacle).
        time: elapsed continuous time at the end (the exact arrival time if it arrived).
        total_reward: sum of the rewards.
    """

    positions: Array
    actions: Array
    rewards: Array
    live: Array
    length: Array
    arrived: Array
    left_domain: Array
    time: Array
    total_reward: Array

    @property
    def arrival_time(self) -> Array:
        """The exact arrival time where the episode reached the target, inf elsewhere."""
        return jnp.where(self.arrived, self.time, jnp.inf)


def _episode(key: Array, params: EnvParams, choose, inputs, limit, start=None,
             target=None) -> Trajectory:
    """The masked episode scan shared by ``rollout``, ``replay`` and ``fly_feedback``.

    ``choose(policy_key, obs, state, input)`` gives each step's action; steps after the end,
    or beyond ``limit``, are held and recorded as dead. The episode starts at ``start``
    (default ``params.start``, also with a ``start_box``: these are evaluations) and heads
    for ``target`` (default ``params.target``, also with a ``target_box``).
    """
    start = jnp.asarray(params.start if start is None else start, dtype=jnp.float32)
    if target is not None:
        target = jnp.asarray(target, dtype=jnp.float32)
    state = EnvState(position=start, step=jnp.int32(0), time=jnp.float32(0.0), target=target)
    obs = observe(state, params)

    def one_step(carry, scanned):
        obs, state, done, arrived, left = carry
        step_key, given, index = scanned
        policy_key, env_key = jax.random.split(step_key)
        action = choose(policy_key, obs, state, given)
        next_obs, next_state, reward, terminated, _, info = step(env_key, state, action, params)
        live = ~done & (index < limit)
        state = jax.tree.map(lambda new, old: jnp.where(live, new, old), next_state, state)
        obs = jnp.where(live, next_obs, obs)
        arrived = arrived | (live & info["arrived"])
        left = left | (live & info["left_domain"])
        record = (state.position, jnp.where(live, action, 0), jnp.where(live, reward, 0.0), live)
        return (obs, state, done | (live & terminated) | ~live, arrived, left), record

    keys = jax.random.split(key, params.max_steps)
    initial = (obs, state, jnp.bool_(False), jnp.bool_(False), jnp.bool_(False))
    scanned = (keys, inputs, jnp.arange(params.max_steps))
    (_, state, _, arrived, left), (positions, actions, rewards, live) = jax.lax.scan(
        one_step, initial, scanned
    )
    positions = jnp.concatenate([start[None], positions])
    return Trajectory(
        positions=positions,
        actions=actions,
        rewards=rewards,
        live=live,
        length=state.step,
        arrived=arrived,
        left_domain=left,
        time=state.time,
        total_reward=rewards.sum(),
    )


def rollout(key: Array, params: EnvParams, policy, start=None, target=None) -> Trajectory:
    """Runs one episode with ``policy(key, obs) -> action`` for up to ``max_steps`` steps.

    A fixed-length ``lax.scan``: after the episode ends the state is held and nothing more
    is recorded, so the function is jittable and vmappable (over keys, params or starts).

    Args:
        key: PRNG key, split for the policy at each step.
        params: the environment.
        policy: pure function of (key, obs) returning an action (``EnvParams.action_dtype``).
        start: (2,) where the episode starts (default ``params.start``, also when the
            environment draws training starts from a ``start_box``): e.g. points a policy
            never trained from.
        target: (2,) the target ball's centre (default ``params.target``, also when the
            environment draws training targets from a ``target_box``).

    Returns:
        A ``Trajectory``.
    """
    def choose(policy_key, obs, _, __):
        return policy(policy_key, obs)

    no_inputs = jnp.zeros(params.max_steps, jnp.int32)
    return _episode(key, params, choose, no_inputs, params.max_steps, start, target)


def fly_feedback(key: Array, params: EnvParams, policy) -> Trajectory:
    """Runs one episode with ``policy(position) -> action``: feedback on the true position
    (an optimum's or a planner's policy on its own grid), where ``rollout``'s policy sees
    only the observed cell.

    Args:
        key: PRNG key of the episode (its noise).
        params: the environment.
        policy: pure function of the position (2,) returning an action.

    Returns:
        A ``Trajectory``.
    """
    def choose(_, __, state, ___):
        return policy(state.position)

    no_inputs = jnp.zeros(params.max_steps, jnp.int32)
    return _episode(key, params, choose, no_inputs, params.max_steps)


def finer_substeps(params: EnvParams, refinement: int) -> EnvParams:
    """``params`` with ``refinement`` times its substeps: the same steps, integrated more
    finely (how a flight is checked against the true field)."""
    return dataclasses.replace(params, substeps=params.substeps * refinement)


def replay(params: EnvParams, actions: Array, length=None, key: Array | None = None,
           start=None, target=None):
    """Flies a given action sequence from the start (open loop), e.g. a learned path again.

    Args:
        params: the environment (e.g. one with more ``substeps`` than the path was made in).
        actions: (max_steps,) actions (integers, or angles with continuous headings);
            shorter sequences are padded with zeros.
        length: how many of them to take (default all); the episode is truncated after
            that many steps if it has not ended, so a path that arrived in training but not
            here ends without arriving.
        key: PRNG key for the environment steps (default ``jax.random.key(0)``).
        start: (2,) where the flight starts (default ``params.start``).
        target: (2,) the target ball's centre (default ``params.target``).

    Returns:
        A ``Trajectory``.
    """
    actions = jnp.asarray(actions, params.action_dtype)
    if actions.ndim != 1 or actions.shape[0] > params.max_steps:
        raise ValueError(
            f"actions must be a 1-D sequence of at most max_steps = {params.max_steps} "
            f"actions, got shape {actions.shape}"
        )
    actions = jnp.pad(actions, (0, params.max_steps - actions.shape[0]))
    limit = params.max_steps if length is None else length
    key = jax.random.key(0) if key is None else key
    return _episode(key, params, lambda _, __, ___, given: given, actions, limit, start,
                    target)


class IntegrationError(NamedTuple):
    """How far an environment's flights are from the same actions flown much more finely.

    Attributes:
        end_distance: (sequences,) distance between the end points of the two flights.
        arrival_error: (sequences,) relative difference of the arrival times where both
            flights arrive (nan elsewhere).
        outcome_agrees: (sequences,) whether both flights end the same way (arrive, leave,
            or run out of steps) after the same number of steps.
        substeps: the environment's substeps; ``reference_substeps`` the fine flight's.
        reference_substeps: substeps of the reference flight.
    """

    end_distance: np.ndarray
    arrival_error: np.ndarray
    outcome_agrees: np.ndarray
    substeps: int
    reference_substeps: int


def integration_error(params: EnvParams, sequences: int = 8, refinement: int = 64,
                      seed: int = 0) -> IntegrationError:
    """Flies random action sequences with ``params`` and ``refinement`` times finer.

    The sequences hold each heading for a random number of steps and turn by a few headings
    at a time, so that they wander across the field rather than jitter on the spot.

    Args:
        params: the environment to check.
        sequences: number of random sequences of ``max_steps`` actions.
        refinement: the reference flight takes this many times more substeps.
        seed: seed of the sequences.

    Returns:
        An ``IntegrationError``.
    """
    _checks.integer_at_least("sequences", sequences, 1)
    _checks.integer_at_least("refinement", refinement, 2)
    rng = np.random.default_rng(seed)
    turns = rng.integers(-2, 3, size=(sequences, params.max_steps))
    n_headings = params.n_headings or 60  # continuous headings: the same walk in angles
    start_heading = rng.integers(0, n_headings, size=(sequences, 1))
    indices = (start_heading + np.cumsum(turns, axis=1)) % n_headings
    actions = jnp.asarray(2 * np.pi * indices / n_headings if params.continuous_headings
                          else indices, params.action_dtype)
    fine = finer_substeps(params, refinement)
    flights = [jax.jit(jax.vmap(lambda a, p=p: replay(p, a)))(actions) for p in (params, fine)]
    coarse, reference = jax.tree.map(np.asarray, flights)
    end = lambda t: t.positions[np.arange(sequences), t.length]  # noqa: E731
    both = coarse.arrived & reference.arrived
    arrival_error = np.where(both, np.abs(coarse.time - reference.time)
                             / np.where(both, reference.time, 1.0), np.nan)
    agrees = ((coarse.arrived == reference.arrived) & (coarse.left_domain == reference.left_domain)
              & (coarse.length == reference.length))
    return IntegrationError(
        end_distance=np.linalg.norm(end(coarse) - end(reference), axis=-1),
        arrival_error=arrival_error, outcome_agrees=agrees, substeps=params.substeps,
        reference_substeps=fine.substeps,
    )
