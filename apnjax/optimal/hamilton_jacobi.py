"""A ground truth for any field: the Hamilton-Jacobi time-to-reach map and its optimal path.

The set of points that can reach the target ball within a time tau is the zero sublevel set
of V(r, -tau), where V solves the backward reachability equation

    dV/dt + min(0, f . grad V - v0 |grad V|) = 0,   V(r, 0) = |r - target| - radius,

the level-set form of the front dphi/dt + v0 |grad phi| + f . grad phi = 0. It is solved with
``hj_reachability`` (upwind WENO/ENO differences, TVD Runge-Kutta in time, Lax-Friedrichs
dissipation) on a regular grid over the domain; nothing is assumed about the field's
strength, so flows faster than v0 (where fast marching on a Randers metric fails) work.
Recording when V turns non-positive at every node gives the time-to-reach map T(r). The
optimal feedback heading is n = -grad T / |grad T|, the opposite of the front's normal; it
is taken from grad V when the front passes each node, because V stays smooth at the edge of
the region that can reach the ball, where T jumps to inf and optimal paths in strong flows
run close by.

An unsteady field f(r, t) has no time-to-reach map independent of the departure time, so
its front runs forwards from the start instead (``front="start"``): the same solver on the
time-reversed dynamics -f(r, -t) - v0 u grows the set the particle can reach, from the small
ball it reaches first, until it touches the target ball; that time is T*. Its flight steers
by the tube that reaches the ball by T* (solved backwards in the field's own time), because
the forward front's normals lead away from the start but never back to the target.

The reported optimum comes with a certificate: the feedback heading is flown from the start
in the true field with the environment's integrator (``apnjax.dynamics.rk4_step``, heading
held over each step) and the time it really takes to enter the ball is measured. A flown
path is a real one, so its time can only be above T*; its agreement with the grid's T is the
evidence that the grid resolves the field (on rough fields it may not: compare grids). Where
the optimum skirts the edge of the reachable region (strong flows), a coarse grid's heading
can miss the ball and the flown time is inf: the linear flow with k = 1 needs about 201
nodes a side.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.ndimage import map_coordinates

from apnjax import _checks, dynamics
from apnjax import obstacles as obstacle_shapes
from apnjax.fields import Field
from apnjax.optimal import flight as flights

# hj_reachability's schemes by name: spatial order / TVD Runge-Kutta order.
ACCURACIES = ("low", "medium", "high", "very_high")
# The map is computed until the front has passed the start by this fraction of T*, so that
# the nodes around the start, which the path's first steps need, hold arrival times.
_OVERRUN = 0.05
_FLIGHT_BLOCK = 1024
# Default limit of the march, in domain diagonals at v0. Numerical dissipation lets the front
# creep on where it physically stalls, so an unreachable start costs the whole march.
_DIAGONALS = 4.0
FRONTS = ("auto", "target", "start")
# A front from the start begins as the ball this many grid spacings wide that the particle
# can reach first, and reaches the target when it touches one of this many circle points.
_SEED_SPACINGS = 1.5
_GOAL_POINTS = 128
_CHECKED_TIMES = 9
# The unsteady feedback: the tube reaching the ball by T* (1 + slack), the first slack
# whose tube holds the start, kept at this many times.
_DEADLINE_SLACK = (0.002, 0.01, 0.03, 0.1)
_SNAPSHOTS = 96


class HJSolution(NamedTuple):
    """The HJ ground truth for one start and target ball.

    Attributes:
        time: T*, the time-to-reach at the start interpolated from the grid solution
            (inf if the front did not reach the start within ``max_time``).
        path: (n, 2) the certificate path: the optimal feedback heading flown from the start
            in the true field, ending where it enters the ball (or where it stopped);
            empty (0, 2) if unreachable.
        reachable: whether the front reached the start within ``max_time``.
        flown_time: the time the certificate path takes to enter the ball (inf if it left
            the domain or ran out of steps first).
        headings: (n - 1,) heading psi (radians) held over each flown step.
        arrival_times: (nx, ny) with ``front="target"``: the time-to-reach the ball from
            every node (0 inside); with ``front="start"``: the earliest time the particle
            can be at each node. inf where the front had not arrived when the solve stopped.
        x: (nx,) node coordinates along x.
        y: (ny,) node coordinates along y.
        front: where the front started, "target" or "start" (see ``hj``).
    """

    time: float
    path: np.ndarray
    reachable: bool
    flown_time: float
    headings: np.ndarray
    arrival_times: np.ndarray
    x: np.ndarray
    y: np.ndarray
    front: str = "target"


def _particle_dynamics(field: Field, v0, obstacles=(), reverse=False):
    """dr/dt = f(r, t) + v0 u, |u| <= 1, as hj_reachability dynamics (control minimises V).

    Inside ``obstacles`` the drift is zero: no path goes there (V is held above zero), and
    the field there (e.g. a cylinder flow's singular centre) must not set the time step.
    ``reverse`` gives the time-reversed dynamics -f(r, -t) - v0 u, whose backward
    reachable tube from the start is the forward one of the particle (the solver's time runs
    from 0 down, the particle's from 0 up)."""
    import hj_reachability

    sign = -1.0 if reverse else 1.0

    class Particle(hj_reachability.ControlAndDisturbanceAffineDynamics):
        def __init__(self):
            super().__init__(
                control_mode="min",
                disturbance_mode="max",
                control_space=hj_reachability.sets.Ball(jnp.zeros(2), 1.0),
                disturbance_space=hj_reachability.sets.Box(jnp.zeros(1), jnp.zeros(1)),  # none
            )

        def open_loop_dynamics(self, state, time):
            drift = sign * dynamics.drift(field, state, -time if reverse else time)
            if obstacles:
                free = obstacle_shapes.signed_distance(obstacles, state) > 0.0
                return jnp.where(free, drift, 0.0)
            return drift

        def control_jacobian(self, state, time):
            return sign * v0 * jnp.eye(2)

        def disturbance_jacobian(self, state, time):
            return jnp.zeros((2, 1))

    return Particle()


def _tube_problem(field, v0, lower, upper, center, radius, shape, accuracy, obstacles=(),
                  reverse=False):
    """The grid, dynamics, solver settings and initial V = |r - center| - radius of a
    reachable tube, and the obstacles' state constraint (None without obstacles)."""
    import hj_reachability

    grid = hj_reachability.Grid.from_lattice_parameters_and_boundary_conditions(
        hj_reachability.sets.Box(lower, upper), shape
    )
    particle = _particle_dynamics(field, v0, obstacles, reverse=reverse)
    settings = hj_reachability.SolverSettings.with_accuracy(
        accuracy, hamiltonian_postprocessor=hj_reachability.solver.backwards_reachable_tube
    )
    values = jnp.linalg.norm(grid.states - center, axis=-1) - radius
    avoid = None
    if obstacles:
        # A state constraint: V >= -(distance to the nearest obstacle), positive inside one,
        # so the front never enters an obstacle (reach-avoid).
        avoid = -obstacle_shapes.signed_distance(obstacles, grid.states)
        values = jnp.maximum(values, avoid)
    return grid, particle, settings, values, avoid


@functools.partial(jax.jit, static_argnames=("shape", "accuracy", "forward"))
def _time_to_reach(field, v0, lower, upper, seed_center, seed_radius, goal, seed_time,
                   max_time, shape, accuracy, obstacles=(), forward=False):
    """Marches the front out of the seed ball until it reaches a goal point.

    From the target (``forward`` false): the seed is the target ball, the goal the start,
    the map the time-to-reach the ball. From the start (``forward``, for unsteady fields):
    the seed is the small ball the particle can reach by ``seed_time``, the goal points lie
    on the target ball's circle, the map the earliest time the particle can be at a node.

    Returns the arrival map (nx, ny), the front's outward normal at each node when it
    arrived there (nx, ny, 2; zero where it never did) and the first time a goal point was
    reached.
    """
    grid, particle, settings, values, avoid = _tube_problem(
        field, v0, lower, upper, seed_center, seed_radius, shape, accuracy, obstacles, forward)
    inside = values <= 0
    arrival = jnp.where(inside, seed_time, jnp.inf)
    normal = jnp.where(inside[..., None], grid.grad_values(values), 0.0)
    at_goal = jax.vmap(grid.interpolate, in_axes=(None, 0))

    def crossing_time(t0, t1, v0_, v1_):
        # tau at which V crosses 0 between two solver steps (V linear in between).
        return -t0 + (t0 - t1) * v0_ / jnp.maximum(v0_ - v1_, 1e-30)

    # The front has stalled (nothing more can reach the ball in the domain) once no node has
    # been reached for as long again as it took to reach the last one, plus a few cells' time.
    stall = 4.0 * jnp.min(jnp.asarray(grid.spacings)) / v0

    def running(carry):
        t, _, _, _, goal_time, latest = carry
        return (-t < max_time) & (-t < (1 + _OVERRUN) * goal_time) & (-t < 2 * latest + stall)

    def advance(carry):
        t, values, arrival, normal, goal_time, latest = carry
        t1, values1 = settings.time_integrator(settings, particle, grid, t, values, -max_time)
        if obstacles:
            values1 = jnp.maximum(values1, avoid)
        arrived = (values > 0) & (values1 <= 0)
        arrival = jnp.where(arrived, crossing_time(t, t1, values, values1), arrival)
        # The front's normal is the optimal heading (from the start) or its opposite (from
        # the target); V stays smooth where T does not (at the edge of the region that can
        # reach the ball), so record it here.
        normal = jnp.where(arrived[..., None], grid.grad_values(values1), normal)
        before, after = at_goal(values, goal), at_goal(values1, goal)
        crossings = jnp.where((before > 0) & (after <= 0),
                              crossing_time(t, t1, before, after), jnp.inf)
        goal_time = jnp.where(jnp.isinf(goal_time), jnp.min(crossings), goal_time)
        latest = jnp.where(jnp.any(arrived), -t1, latest)
        return t1, values1, arrival, normal, goal_time, latest

    goal_time = jnp.where(jnp.min(at_goal(values, goal)) <= 0, seed_time, jnp.inf)
    _, _, arrival, normal, goal_time, _ = jax.lax.while_loop(
        running, advance, (-seed_time, values, arrival, normal, goal_time, seed_time)
    )
    return arrival, normal, goal_time


def _feedback(descent, lower, spacing, deadline=None):
    """n(r, t): the interpolated heading field ``descent``, unit length.

    ``descent`` is (2, nx, ny), or with a ``deadline`` (K, 2, nx, ny): snapshots at the times
    deadline * (1 - k / (K - 1)), interpolated linearly in time as well."""

    def heading(r, t):
        index = (r - lower) / spacing
        coordinates = [index[0:1], index[1:2]]
        if deadline is None:
            components = [descent[0], descent[1]]
        else:
            count = descent.shape[0]
            frame = jnp.clip((deadline - t) / deadline * (count - 1), 0.0, count - 1.0)
            coordinates = [jnp.reshape(frame, (1,))] + coordinates
            components = [descent[:, 0], descent[:, 1]]
        direction = jnp.stack(
            [map_coordinates(component, coordinates, order=1, mode="nearest")[0]
             for component in components]
        )
        return direction / jnp.maximum(jnp.linalg.norm(direction), 1e-30)

    return heading


@functools.partial(jax.jit, static_argnames=("n_steps",))
def _fly(field, descent, lower, spacing, upper, start, center, radius, v0, h, n_steps,
         obstacles=(), deadline=None):
    """Flies n = descent(r) / |descent(r)| (or descent(r, t), see ``_feedback``) with RK4
    from t = 0 until the ball is entered.

    Returns positions (n_steps + 1, 2) held after the end, headings (n_steps,), the number of
    steps taken, whether it arrived, and the arrival time.
    """
    feedback = _feedback(descent, lower, spacing, deadline)

    def one_step(carry, _):
        r, done, time, steps, arrived = carry
        direction = feedback(r, time)
        r1, _, hit, fraction, point = dynamics.move_into_ball(field, r, direction, v0, h, center,
                                                              radius, t=time)
        outside = flights.stopped(r, r1, lower, upper, obstacles)
        live = ~done
        new_r = jnp.where(hit, point, r1)
        carry = (
            jnp.where(live, new_r, r),
            done | hit | outside,
            jnp.where(live, time + fraction * h, time),
            steps + live,
            arrived | (live & hit),
        )
        return carry, (carry[0], jnp.arctan2(direction[1], direction[0]))

    initial = (start, jnp.bool_(False), jnp.zeros(()), jnp.int32(0), jnp.bool_(False))
    (_, _, time, steps, arrived), (positions, headings) = jax.lax.scan(
        one_step, initial, None, length=n_steps
    )
    return jnp.concatenate([start[None], positions]), headings, steps, arrived, time


@functools.partial(jax.jit, static_argnames=("shape", "accuracy", "snapshots"))
def _deadline_headings(field, v0, lower, upper, center, radius, start, deadline, shape,
                       accuracy, snapshots, obstacles=()):
    """The feedback that reaches the ball by ``deadline``, for an unsteady field.

    Solves the backward reachable tube of the ball from t = deadline down to t = 0 in the
    field's own time: V(r, t) <= 0 where the ball can still be reached by the deadline. The
    heading -grad V / |grad V| closes the loop (a forward front's normal does not: its paths
    diverge from the start and never steer back). Returns the headings at ``snapshots``
    times deadline * (1 - k / (snapshots - 1)), (snapshots, 2, nx, ny), and V(start, 0).
    """
    grid, particle, settings, values, avoid = _tube_problem(
        field, v0, lower, upper, center, radius, shape, accuracy, obstacles)

    def descent(values):
        return -jnp.moveaxis(grid.grad_values(values), -1, 0)

    def to_snapshot(carry, target_time):
        def advance(state):
            t, values = state
            t1, values1 = settings.time_integrator(settings, particle, grid, t, values,
                                                   target_time)
            return t1, jnp.maximum(values1, avoid) if obstacles else values1

        carry = jax.lax.while_loop(lambda state: state[0] > target_time, advance, carry)
        return carry, descent(carry[1])

    times = deadline * (1.0 - jnp.arange(1, snapshots) / (snapshots - 1))
    (_, final), later = jax.lax.scan(to_snapshot, (deadline, values), times)
    headings = jnp.concatenate([descent(values)[None], later])
    return headings, grid.interpolate(final, start)


def _grid_shape(grid) -> tuple[int, int]:
    shape = (grid, grid) if np.ndim(grid) == 0 else tuple(grid)
    if len(shape) != 2:
        raise ValueError(f"grid must be an integer or a pair (nx, ny), got {grid!r}")
    for count in shape:
        _checks.integer_at_least("grid", count, 8)
    return int(shape[0]), int(shape[1])


def _domain_box(domain) -> tuple[np.ndarray, np.ndarray]:
    box = np.asarray(domain, dtype=np.float64)
    if box.shape != (4,):
        raise ValueError(f"domain must be (x_min, x_max, y_min, y_max), got {domain!r}")
    _checks.finite("domain", box)
    lower, upper = box[[0, 2]], box[[1, 3]]
    if not np.all(upper > lower):
        raise ValueError(f"domain must have x_max > x_min and y_max > y_min, got {domain!r}")
    return lower, upper


def hj(
    field: Field,
    domain,
    start,
    target,
    *,
    radius: float,
    grid=201,
    v0: float = 1.0,
    accuracy: str = "very_high",
    max_time: float | None = None,
    flight_step: float | None = None,
    obstacles=(),
    front: str = "auto",
) -> HJSolution:
    """The minimum time from ``start`` into the ball around ``target``, for any field.

    The path is confined to the domain (as in the environment): the grid covers it and the
    certificate flight stops if it leaves.

    Args:
        field: any ``apnjax.fields`` field (analytic, ``from_grid``, GRF, callable).
        domain: (x_min, x_max, y_min, y_max) covered by the grid.
        start: (x, y) start, inside the domain.
        target: (x, y) centre of the target ball, inside the domain.
        radius: radius of the target ball (> 0); a few grid spacings or more resolves it.
        grid: nodes per side, or (nx, ny) (each >= 8). 201 reproduces the exact optima of the
            linear and shear flows to about 0.1% (see ``benchmarks/optimal_convergence.py``).
        v0: self-propulsion speed (> 0).
        accuracy: hj_reachability's scheme: ``"low"`` (first order), ``"medium"`` (ENO2),
            ``"high"`` (WENO3) or ``"very_high"`` (WENO5, default). Higher orders are
            exact-er on smooth fields; on rough fields (GRF at the node scale) WENO5 can
            create spurious reachable islands: compare with ``"low"`` and the flown time.
        max_time: stop the front after this time (default: 4 domain diagonals at v0). A
            start not reached by then is reported unreachable; as the front can creep on
            numerically where it physically stalls, an unreachable start costs the whole
            march (about max_time / (0.75 cell / (v0 + max |f|)) solver steps).
        flight_step: time step of the certificate flight (default: half the time the
            fastest speed on the grid needs to cross one cell).
        obstacles: a tuple of ``apnjax.obstacles`` the path must avoid: a state constraint
            on V (the front does not enter them) and the end of a flight that does. Resolve
            them with a few grid spacings across their narrowest part.
        front: where the front starts. ``"target"``: out of the target ball backwards in
            time, giving the time-to-reach from every node (steady fields only).
            ``"start"``: out of the start forwards in time, the only way for an unsteady
            field (whose optimum depends on when the particle is where); the map is then
            the earliest time the particle can be at each node and the feedback heading
            the front's normal there. ``"auto"`` (default): "start" for unsteady fields,
            "target" for steady ones.

    Returns:
        An ``HJSolution``.

    Raises:
        ValueError: bad domain/start/target/radius/grid/v0/accuracy/max_time/front, a
            field that is NaN or inf somewhere on the grid, or an unsteady field not known
            over [0, max_time].
    """
    lower, upper = _domain_box(domain)
    _checks.point_in_box("start", start, lower, upper)
    _checks.point_in_box("target", target, lower, upper)
    _checks.target_radius("radius", radius)
    _checks.positive("v0", v0)
    _checks.one_of("accuracy", accuracy, ACCURACIES)
    obstacles = obstacle_shapes.check(obstacles)
    obstacle_shapes.check_outside("start", start, obstacles)
    obstacle_shapes.check_outside("target", target, obstacles)
    shape = _grid_shape(grid)
    _checks.one_of("front", front, FRONTS)
    if front == "auto":
        front = "target" if field.steady else "start"
    if front == "target" and not field.steady:
        raise ValueError("front='target' needs a steady field; an unsteady field's optimum "
                         "depends on the departure time: use front='start'")
    window = field.time_range()
    if max_time is None:
        max_time = _DIAGONALS * float(np.linalg.norm(upper - lower)) / float(v0)
        if window is not None:
            max_time = min(max_time, window[1])
    _checks.positive("max_time", max_time)
    if window is not None and (window[0] > 0.0 or window[1] < max_time):
        raise ValueError(f"the field is known for t in [{window[0]:g}, {window[1]:g}] but the "
                         f"front runs over [0, max_time] = [0, {max_time:g}]")
    if flight_step is not None:
        _checks.positive("flight_step", flight_step)
    start = np.asarray(start, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)

    x = np.linspace(lower[0], upper[0], shape[0])
    y = np.linspace(lower[1], upper[1], shape[1])
    nodes = jnp.asarray(np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1), dtype=jnp.float32)
    # An unsteady field is checked (and its top speed taken) at a few times of the march.
    times = [0.0] if field.steady else np.linspace(0.0, max_time, _CHECKED_TIMES)
    free = obstacle_shapes.free_nodes(obstacles, x, y)
    flow = np.concatenate([np.asarray(dynamics.drift(field, nodes, jnp.float32(t)))[free]
                           for t in times])
    if not np.all(np.isfinite(flow)):
        bad = int(np.sum(~np.all(np.isfinite(flow), axis=-1)))
        raise ValueError(f"field must be finite on the grid outside the obstacles; it is NaN "
                         f"or inf at {bad} node(s)")

    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    forward = front == "start"
    if forward:
        # The particle's reachable set after a short time tau is, to first order, the ball of
        # radius v0 tau around where the flow carries the start: a ball the grid resolves.
        spacing = (upper - lower) / (np.array(shape) - 1)
        seed_radius = _SEED_SPACINGS * float(np.max(spacing))
        seed_time = seed_radius / float(v0)
        drift = np.asarray(dynamics.drift(field, f32(start), 0.0), dtype=np.float64)
        seed_center = start + seed_time * drift
        angles = np.linspace(0.0, 2.0 * np.pi, _GOAL_POINTS, endpoint=False)
        goal = target + radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        goal = np.clip(goal, lower, upper)
    else:
        seed_center, seed_radius, seed_time, goal = target, radius, 0.0, start[None]
    arrival, normal, start_time = _time_to_reach(
        field,
        f32(v0),
        f32(lower),
        f32(upper),
        f32(seed_center),
        f32(seed_radius),
        f32(goal),
        f32(seed_time),
        f32(max_time),
        shape,
        accuracy,
        obstacles,
        forward,
    )
    arrival = np.asarray(arrival, dtype=np.float64)
    time = float(start_time)
    if not math.isfinite(time):
        return HJSolution(
            math.inf, np.zeros((0, 2)), False, math.inf, np.zeros((0,)), arrival, x, y, front
        )

    spacing = (upper - lower) / (np.array(shape) - 1)
    # From the target the optimal heading opposes the front's normal; from the start it is
    # the normal (the optimal path to a node leaves along the front that passes it).
    descent = (1.0 if forward else -1.0) * jnp.moveaxis(normal, -1, 0)
    if flight_step is None:
        fastest = float(v0) + float(np.max(np.linalg.norm(flow, axis=-1)))
        flight_step = 0.5 * float(np.min(spacing)) / fastest
    # Room for three times T*, rounded up so that similar problems share one compilation.
    n_steps = _FLIGHT_BLOCK * math.ceil((3.0 * time / flight_step + 16) / _FLIGHT_BLOCK)
    steering = {}
    if forward:
        # The forward front's normals lead from the start but do not steer back to the
        # ball: fly the feedback of the tube that reaches the ball by T* instead, with a
        # little slack, more if the start is not inside the tube.
        for slack in _DEADLINE_SLACK:
            deadline = f32(time * (1.0 + slack))
            descent, at_start = _deadline_headings(
                field, f32(v0), f32(lower), f32(upper), f32(target), f32(radius), f32(start),
                deadline, shape, accuracy, _SNAPSHOTS, obstacles)
            if float(at_start) < 0.0:
                break
        steering = dict(deadline=deadline)
    positions, headings, steps, arrived, flown = _fly(
        field,
        descent,
        f32(lower),
        f32(spacing),
        f32(upper),
        f32(start),
        f32(target),
        f32(radius),
        f32(v0),
        f32(flight_step),
        n_steps,
        obstacles,
        **steering,
    )
    steps = int(steps)
    return HJSolution(
        time=time,
        path=np.asarray(positions, dtype=np.float64)[: steps + 1],
        reachable=True,
        flown_time=float(flown) if bool(arrived) else math.inf,
        headings=np.asarray(headings, dtype=np.float64)[:steps],
        arrival_times=arrival,
        x=x,
        y=y,
        front=front,
    )
