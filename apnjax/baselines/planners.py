"""Dijkstra and A* on a lattice with the temporal edge cost of the SI (section D).

The nodes are the centres of square-or-rectangular cells covering the domain (for an
environment: its observation cells). An edge joins a node to each neighbour of an 8- or
16-point stencil and costs t = |dX| / s, where s is the largest speed the particle can have
*along* the displacement dX: with e = dX / |dX| and f the field, v0 n + f = s e has the
solution s = f.e + sqrt(v0^2 - |f|^2 + (f.e)^2); the edge does not exist when the
discriminant is negative or s <= 0 (the particle cannot move that way). f is evaluated at the
edge midpoint, a second-order estimate of the field along the edge.

The planned time is the graph's own estimate. The time that counts is the one the path takes
when it is flown in the true field (``follow``): the particle keeps, one RK4 step at a time,
the heading that makes its total velocity point at the next waypoint, and moves on to the
following one once it passes the line through the waypoint normal to the path.

A* runs as Dijkstra on potential-reduced costs c(u, v) - h(u) + h(v) with the SI's heuristic
h = |r - target| / max s; for a consistent h this settles nodes in exactly the order A* does
and gives the same optimal cost (it is how A* is usually proven correct). So both planners use
``scipy.sparse.csgraph.dijkstra`` and no hand-written heap; networkx, which has A*, is not a
dependency of apnjax. scipy does not stop at the target, so the speed-up A* buys on large
graphs (fewer settled nodes) is not realised here; the paths and costs are A*'s.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse
from scipy.sparse import csgraph

from apnjax import _checks, dynamics
from apnjax import obstacles as obstacle_shapes
from apnjax.env import EnvParams
from apnjax.fields import Field

Array = jax.Array

METHODS = ("dijkstra", "astar")
STENCILS = (8, 16)

_KING_MOVES = ((1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
_KNIGHT_MOVES = ((1, 2), (2, 1), (-1, 2), (-2, 1), (1, -2), (2, -1), (-1, -2), (-2, -1))


class Lattice(NamedTuple):
    """The planning graph.

    Attributes:
        x: (nx,) node x coordinates.
        y: (ny,) node y coordinates; node (i, j) has index i * ny + j, as ``env.cell_index``.
        costs: (nx ny, nx ny) sparse matrix of edge travel times (feasible edges only).
        max_speed: the largest edge speed s, which bounds every edge's speed (for A*).
    """

    x: np.ndarray
    y: np.ndarray
    costs: scipy.sparse.csr_matrix
    max_speed: float

    def positions(self) -> np.ndarray:
        """All node positions, shape (nx ny, 2), in index order."""
        grid_x, grid_y = np.meshgrid(self.x, self.y, indexing="ij")
        return np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)

    def nearest(self, point) -> int:
        """The index of the node nearest to ``point``."""
        i = int(np.argmin(np.abs(self.x - point[0])))
        j = int(np.argmin(np.abs(self.y - point[1])))
        return i * len(self.y) + j


class PlanResult(NamedTuple):
    """A planned lattice path and how it fares in the true field.

    Attributes:
        path: (n, 2) the lattice nodes from the start's node to the target's node;
            (0, 2) when the target cannot be reached on the lattice.
        planned_time: the sum of the edge costs (inf when unreachable).
        reachable: whether the lattice holds a path to the target.
        followed_time: the time the path takes when flown in the true field from the true
            start to the target ball (inf if the flight does not arrive).
        arrived: whether the flight reached the target ball within its time limit.
        followed_path: (m, 2) the flight: the start and the position after each integration
            step up to its end; (0, 2) when unreachable.
    """

    path: np.ndarray
    planned_time: float
    reachable: bool
    followed_time: float
    arrived: bool
    followed_path: np.ndarray


def speed_along(f: Array, direction: Array, v0) -> tuple[Array, Array]:
    """The largest speed s with v0 n + f = s e for a unit heading n, and whether it exists.

    Args:
        f: field values, shape (..., 2).
        direction: unit vectors e, shape (..., 2).
        v0: self-propulsion speed.

    Returns:
        (s, feasible): s = f.e + sqrt(v0^2 - |f|^2 + (f.e)^2) (0 where infeasible) and a bool
        array, true where the discriminant is >= 0 and s > 0.
    """
    along = jnp.sum(f * direction, axis=-1)
    discriminant = v0**2 - jnp.sum(f * f, axis=-1) + along**2
    speed = along + jnp.sqrt(jnp.maximum(discriminant, 0.0))
    feasible = (discriminant >= 0.0) & (speed > 0.0)
    return jnp.where(feasible, speed, 0.0), feasible


def _spacing_pair(spacing) -> np.ndarray:
    pair = np.broadcast_to(np.asarray(spacing, dtype=float), (2,)).copy()
    _checks.positive("spacing", pair)
    return pair


def _axis_nodes(low, high, h, name) -> np.ndarray:
    # Cells of width h from ``low``; a small slack keeps 5.3 / 0.1 (or a float32 0.1) from
    # flooring to 52.
    count = int(math.floor((high - low) / h + 1e-6))
    if count < 2:
        raise ValueError(f"spacing must fit at least 2 cells along {name}, got {count}")
    return low + (np.arange(count) + 0.5) * h


def lattice(field: Field, domain, spacing, *, v0=1.0, neighbours: int = 8,
            obstacles=()) -> Lattice:
    """Builds the planning graph over the cell centres of ``domain``.

    Args:
        field: the external field.
        domain: (x_min, x_max, y_min, y_max).
        spacing: cell size h, or (h_x, h_y); nodes sit at x_min + (i + 1/2) h_x, ...
        v0: self-propulsion speed (> 0).
        neighbours: stencil size, 8 (king moves) or 16 (plus knight moves).
        obstacles: a tuple of ``apnjax.obstacles``; edges that enter one are left out.

    Returns:
        The ``Lattice``.

    Raises:
        ValueError: bad domain, spacing, v0 or stencil, or a field that is not finite on the
            lattice.
    """
    _checks.one_of("neighbours", neighbours, STENCILS)
    _checks.positive("v0", v0)
    x_min, x_max, y_min, y_max = _domain(domain)
    h = _spacing_pair(spacing)
    x, y = _axis_nodes(x_min, x_max, h[0], "x"), _axis_nodes(y_min, y_max, h[1], "y")
    nx, ny = len(x), len(y)
    index = np.arange(nx * ny).reshape(nx, ny)
    grid_x, grid_y = np.meshgrid(x, y, indexing="ij")
    moves = _KING_MOVES + (_KNIGHT_MOVES if neighbours == 16 else ())
    sources, targets, times, speeds = [], [], [], []
    for di, dj in moves:
        source_block = (slice(max(0, -di), nx - max(0, di)), slice(max(0, -dj), ny - max(0, dj)))
        target_block = (slice(max(0, di), nx + min(0, di)), slice(max(0, dj), ny + min(0, dj)))
        displacement = np.array([di * h[0], dj * h[1]])
        length = float(np.hypot(*displacement))
        midpoints = np.stack(
            [grid_x[source_block].ravel() + 0.5 * displacement[0],
             grid_y[source_block].ravel() + 0.5 * displacement[1]], axis=-1
        )
        f = np.asarray(field(jnp.asarray(midpoints)), dtype=float)
        if not np.all(np.isfinite(f)):
            raise ValueError("field must be finite on the lattice; it returned NaN or inf")
        speed, feasible = speed_along(f, displacement / length, float(v0))
        speed, feasible = np.asarray(speed), np.array(feasible)
        if obstacles:
            starts = midpoints - 0.5 * displacement
            feasible &= ~obstacle_shapes.blocked_segments(obstacles, starts,
                                                          starts + displacement)
        sources.append(index[source_block].ravel()[feasible])
        targets.append(index[target_block].ravel()[feasible])
        times.append(length / speed[feasible])
        speeds.append(speed[feasible])
    speeds = np.concatenate(speeds)
    costs = scipy.sparse.csr_matrix(
        (np.concatenate(times), (np.concatenate(sources), np.concatenate(targets))),
        shape=(nx * ny, nx * ny),
    )
    return Lattice(x, y, costs, float(speeds.max()) if speeds.size else 0.0)


def _domain(domain):
    if len(domain) != 4:
        raise ValueError(f"domain must be (x_min, x_max, y_min, y_max), got {domain!r}")
    x_min, x_max, y_min, y_max = (float(v) for v in domain)
    if not (np.isfinite([x_min, x_max, y_min, y_max]).all() and x_max > x_min and y_max > y_min):
        raise ValueError(
            f"domain must be finite with x_max > x_min and y_max > y_min, got {domain!r}"
        )
    return x_min, x_max, y_min, y_max


def shortest_path(graph: Lattice, source: int, target: int, method: str = "dijkstra"):
    """The cheapest node sequence from ``source`` to ``target``.

    Args:
        graph: the lattice.
        source: start node index.
        target: target node index.
        method: ``"dijkstra"`` or ``"astar"`` (see the module docstring).

    Returns:
        (nodes, time): the node indices (empty if unreachable) and the path's cost
        (inf if unreachable).
    """
    _checks.one_of("method", method, METHODS)
    costs = graph.costs
    if method == "astar":
        positions = graph.positions()
        # A lattice without edges has no speed bound; h = 0 is admissible there.
        speed_bound = graph.max_speed if graph.max_speed > 0.0 else math.inf
        potential = np.hypot(*(positions - positions[target]).T) / speed_bound
        costs = costs.tocoo()
        # Consistency makes these >= 0 up to rounding; csgraph needs non-negative weights,
        # and a tiny floor keeps an edge from becoming an explicit zero.
        reduced = np.maximum(costs.data - potential[costs.row] + potential[costs.col], 1e-300)
        costs = scipy.sparse.csr_matrix((reduced, (costs.row, costs.col)), shape=costs.shape)
    distances, predecessors = csgraph.dijkstra(
        costs, directed=True, indices=source, return_predecessors=True
    )
    if not np.isfinite(distances[target]):
        return np.zeros(0, dtype=int), math.inf
    nodes = [target]
    while nodes[-1] != source:
        nodes.append(int(predecessors[nodes[-1]]))
    nodes = np.array(nodes[::-1])
    # The reported time is always the sum of the true edge costs, not the reduced one.
    time = float(np.asarray(graph.costs[nodes[:-1], nodes[1:]]).sum())
    return nodes, time


class FollowResult(NamedTuple):
    """A path flown in the true field (see ``follow``).

    Attributes:
        time: the arrival time (inf if the flight did not arrive).
        arrived: whether it reached the target.
        positions: (m, 2) the start and the position after each step, up to the end.
    """

    time: float
    arrived: bool
    positions: np.ndarray


def _steer(field: Field, position: Array, waypoint: Array, v0, t=0.0) -> Array:
    """The heading making v0 n + f point at ``waypoint`` (straight at it if none does)."""
    offset = waypoint - position
    aim = offset / jnp.maximum(jnp.linalg.norm(offset), 1e-30)
    f = dynamics.drift(field, position, t)
    speed, feasible = speed_along(f, aim, v0)
    return jnp.where(feasible, (speed * aim - f) / v0, aim)


@functools.partial(jax.jit, static_argnames=("max_steps",))
def _fly(field, waypoints, normals, n_waypoints, start, v0, dt, target_radius, max_steps,
         obstacles=()):
    def one_step(carry, _):
        position, index, time, steps, arrived, crashed = carry
        last = index == n_waypoints - 1
        waypoint = waypoints[index]
        direction = _steer(field, position, waypoint, v0, time)
        moved, _, entered, entry_fraction, entry = dynamics.move_into_ball(
            field, position, direction, v0, dt, waypoint, target_radius, t=time)
        # Passing the line through the waypoint normal to the path cannot be missed, unlike a
        # small ball that a sideways drift may skirt; a particle already past it moves on.
        segment = normals[index]
        before = jnp.dot(position - waypoint, segment)
        after = jnp.dot(moved - waypoint, segment)
        crossed = (before >= 0.0) | (after >= 0.0)
        crossing = jnp.where(
            before >= 0.0, 0.0, jnp.clip(before / jnp.minimum(before - after, -1e-30), 0.0, 1.0)
        )
        fraction = jnp.where(crossed, crossing, 1.0)
        use_ball = entered & last & (entry_fraction <= fraction)
        fraction = jnp.where(use_ball, entry_fraction, fraction)
        point = jnp.where(use_ball, entry, position + fraction * (moved - position))
        hit = crossed | use_ball
        # A waypoint reached inside a step ends that step there: no time is lost or invented.
        live = ~arrived & ~crashed
        end = jnp.where(hit, point, moved)
        if obstacles:
            crashed = crashed | (live & obstacle_shapes.first_entry(obstacles, position, end)[0])
            live = live & ~crashed
        position = jnp.where(live, end, position)
        time = time + jnp.where(live, fraction * dt, 0.0)
        steps = steps + live.astype(jnp.int32)
        index = jnp.where(live & hit & ~last, index + 1, index)
        arrived = arrived | (live & hit & last)
        return (position, index, time, steps, arrived, crashed), position

    initial = (start, jnp.int32(0), jnp.float32(0.0), jnp.int32(0), jnp.bool_(False),
               jnp.bool_(False))
    (_, _, time, steps, arrived, _), positions = jax.lax.scan(
        one_step, initial, None, length=max_steps
    )
    return time, steps, arrived, positions


def _next_power_of_two(n: int) -> int:
    return 1 << max(0, (n - 1).bit_length())


def follow(
    field: Field, waypoints, start, *, v0=1.0, dt, target_radius=0.0, max_time, obstacles=()
) -> FollowResult:
    """Flies a polyline in the true field with the dynamics of ``apnjax.dynamics`` (RK4).

    Each step keeps the heading that makes the total velocity v0 n + f point at the current
    waypoint (where no heading does, the heading straight at it) for one RK4 step of length
    ``dt``. A waypoint is reached when the particle crosses the line through it normal to the
    polyline segment that leads to it (so a sideways drift cannot make it miss), the target
    also when the particle enters its ball (``dynamics.first_entry``); the step then ends
    there, and the next waypoint becomes the aim.

    Args:
        field: the external field.
        waypoints: (n, 2) points to visit in order; the last one is the target.
        start: (2,) the start position.
        v0: self-propulsion speed.
        dt: integration step (> 0).
        target_radius: radius of the target ball (>= 0; 0 is a point target).
        max_time: the flight gives up after at least this time (arrived false, time inf).
        obstacles: a tuple of ``apnjax.obstacles``; a step that enters one ends the flight
            there (arrived false).

    Returns:
        A ``FollowResult``.
    """
    _checks.positive("dt", dt)
    _checks.positive("max_time", max_time)
    _checks.target_radius("target_radius", target_radius, point_allowed=True)
    waypoints = np.asarray(waypoints, dtype=np.float32).reshape(-1, 2)
    count = len(waypoints)
    if count == 0:
        raise ValueError("waypoints must hold at least one point")
    # Padding to powers of two bounds the number of compilations over many paths.
    padding = np.repeat(waypoints[-1:], _next_power_of_two(count) - count, axis=0)
    max_steps = _next_power_of_two(int(math.ceil(max_time / dt)))
    start = np.asarray(start, dtype=np.float32)
    padded = np.concatenate([waypoints, padding])
    segments = np.diff(np.concatenate([start[None], padded]), axis=0)
    # A zero-length segment yields a zero normal: its waypoint counts as reached at once.
    normals = segments / np.maximum(np.linalg.norm(segments, axis=-1, keepdims=True), 1e-30)
    time, steps, arrived, positions = _fly(
        field, jnp.asarray(padded), jnp.asarray(normals), jnp.int32(count),
        jnp.asarray(start), v0, dt, target_radius, max_steps, obstacle_shapes.check(obstacles),
    )
    positions = np.concatenate([start[None], np.asarray(positions)[: int(steps)]])
    arrived = bool(arrived)
    return FollowResult(float(time) if arrived else math.inf, arrived, positions)


def plan(
    field: Field,
    domain,
    start,
    target,
    spacing,
    *,
    method: str = "dijkstra",
    neighbours: int = 8,
    v0=1.0,
    target_radius=0.0,
    follow_dt=None,
    max_time_factor: float = 4.0,
    obstacles=(),
) -> PlanResult:
    """Plans the fastest lattice path and flies it in the true field.

    The start and the target are snapped to their nearest lattice nodes for planning; the
    flight starts at the true ``start``, visits the path's nodes after the first and ends in
    the ball of ``target_radius`` around the true ``target``.

    Args:
        field: the external field.
        domain: (x_min, x_max, y_min, y_max); the lattice covers it.
        start: (x, y) start position, inside the domain.
        target: (x, y) target position, inside the domain.
        spacing: cell size h or (h_x, h_y).
        method: ``"dijkstra"`` or ``"astar"``.
        neighbours: 8 or 16 (see ``lattice``).
        v0: self-propulsion speed.
        target_radius: radius of the flight's target ball (>= 0; default 0, a point).
        follow_dt: integration step of the flight; default a tenth of the time the fastest
            edge speed needs for the smaller cell side.
        max_time_factor: the flight gives up after this many times the planned time.
        obstacles: a tuple of ``apnjax.obstacles`` the lattice's edges and the flight avoid.

    Returns:
        A ``PlanResult``. An unreachable target gives ``reachable=False`` and infinite times.

    Raises:
        ValueError: bad method, stencil, domain, spacing, v0, points outside the domain, a
            field that is not finite, a negative ``target_radius`` or a non-positive
            ``follow_dt``/``max_time_factor``.
    """
    _checks.one_of("method", method, METHODS)
    _checks.positive("v0", v0)
    x_min, x_max, y_min, y_max = _domain(domain)
    lower, upper = np.array([x_min, y_min]), np.array([x_max, y_max])
    _checks.point_in_box("start", np.asarray(start, dtype=float), lower, upper)
    _checks.point_in_box("target", np.asarray(target, dtype=float), lower, upper)
    h = _spacing_pair(spacing)
    if follow_dt is not None:
        _checks.positive("follow_dt", follow_dt)
    _checks.positive("max_time_factor", max_time_factor)
    _checks.target_radius("target_radius", target_radius, point_allowed=True)
    obstacles = obstacle_shapes.check(obstacles)
    graph = lattice(field, domain, h, v0=v0, neighbours=neighbours, obstacles=obstacles)
    nodes, planned_time = shortest_path(
        graph, graph.nearest(start), graph.nearest(target), method
    )
    if nodes.size == 0:
        empty = np.zeros((0, 2))
        return PlanResult(empty, math.inf, False, math.inf, False, empty)
    path = graph.positions()[nodes]
    if follow_dt is None:
        # A one-node path on an edgeless lattice has no edge speed: fall back to v0.
        follow_dt = float(h.min()) / (10.0 * (graph.max_speed or float(v0)))
    waypoints = np.concatenate([path[1:-1], np.asarray(target, dtype=float)[None]])
    flight = follow(
        field, waypoints, start, v0=v0, dt=follow_dt, target_radius=target_radius,
        max_time=max_time_factor * max(planned_time, follow_dt), obstacles=obstacles,
    )
    return PlanResult(
        path=path,
        planned_time=planned_time,
        reachable=True,
        followed_time=float(flight.time),
        arrived=bool(flight.arrived),
        followed_path=np.asarray(flight.positions),
    )


def dijkstra(field: Field, domain, start, target, spacing, **options) -> PlanResult:
    """``plan`` with ``method="dijkstra"``; see ``plan`` for the arguments."""
    return plan(field, domain, start, target, spacing, method="dijkstra", **options)


def astar(field: Field, domain, start, target, spacing, **options) -> PlanResult:
    """``plan`` with ``method="astar"``; see ``plan`` for the arguments."""
    return plan(field, domain, start, target, spacing, method="astar", **options)


def _env_cell_size(params: EnvParams) -> tuple[float, float]:
    x_min, x_max, y_min, y_max = (float(v) for v in params.domain)
    nx, ny = params.resolution
    return (x_max - x_min) / nx, (y_max - y_min) / ny


def plan_env(params: EnvParams, *, method: str = "dijkstra", neighbours: int = 8) -> PlanResult:
    """Plans on an environment's observation cells, flying to its target ball.

    Args:
        params: the environment; its field, domain, start, target, target radius, v0 and
            obstacles are used, and its cell size is the lattice spacing.
        method: ``"dijkstra"`` or ``"astar"``.
        neighbours: 8 or 16.

    Returns:
        A ``PlanResult`` (the planned time runs to the target's node, the followed time to
        the entry into the target ball).
    """
    return plan(
        params.field, params.domain, params.start, params.target,
        _env_cell_size(params), method=method, neighbours=neighbours, v0=params.v0,
        target_radius=params.target_radius, obstacles=params.obstacles,
    )
