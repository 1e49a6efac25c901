"""A lattice graph whose edges are straight segments flown exactly in the true field.

Every node of a regular lattice over the domain is joined to its 32 primitive neighbours
(di, dj) with max(|di|, |dj|) <= 3 and gcd(|di|, |dj|) = 1 (the largest angle between two
neighbouring directions is 9.5 degrees). An edge is the straight segment between two nodes;
it is kept only where a heading exists that keeps the particle on it everywhere: with e the
unit direction of the segment and f the field, v0 n + f = s e needs |f . e_perp| <= v0, and
the speed along the segment, s = f . e + sqrt(v0^2 - (f . e_perp)^2), must be > 0. Its time
is the integral of dl / s(l) along the segment, by Gauss-Legendre quadrature on pieces that
end where the segment crosses a node line of a gridded field (the bilinear field is smooth
between those lines and changes slope on them), or on equal pieces for analytic fields.

So every lattice path is admissible and its time an upper bound on the optimum, up to the
quadrature (the flight in ``apnjax.optimal.flight`` checks it). The target ball is a sink:
an edge that enters the ball ends there, costing the time to its entry point, and nodes
inside the ball are dropped. Shortest paths use ``scipy.sparse.csgraph.dijkstra``.

Refinement: ``solve_lattice`` builds the graph on a corridor (all lattice nodes within a
distance of a reference path) or on the whole domain; ``certified`` solves a global lattice
and then corridors around the best path at half the spacing, repeatedly.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.ndimage
import scipy.sparse
from scipy.sparse import csgraph

from apnjax import obstacles as obstacle_shapes
from apnjax.baselines.planners import speed_along
from apnjax.fields import Field

# The 32 primitive neighbour directions of the 7 x 7 stencil.
DIRECTIONS: tuple[tuple[int, int], ...] = tuple(
    (di, dj)
    for di in range(-3, 4)
    for dj in range(-3, 4)
    if (di, dj) != (0, 0) and math.gcd(abs(di), abs(dj)) == 1
)
assert len(DIRECTIONS) == 32

_GAUSS_POINTS = 3  # Gauss-Legendre points per piece between node lines
_ANALYTIC_PIECES = 4  # equal pieces per edge for analytic fields (times 3 points)
_CHUNK_POINTS = 2**22  # field evaluations per compiled batch (bounds memory)


class LatticePath(NamedTuple):
    """The fastest path on one lattice.

    Attributes:
        time: the graph's time (sum of the exact edge times; inf if unreachable).
        path: (n, 2) the nodes from the start, ending at the entry point into the ball;
            (0, 2) if unreachable.
        spacing: the lattice spacing.
        nodes: the number of lattice nodes in the graph.
        edges: the number of feasible edges.
    """

    time: float
    path: np.ndarray
    spacing: float
    nodes: int
    edges: int


def _gauss_legendre(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes in [0, 1] and weights summing to 1."""
    x, w = np.polynomial.legendre.leggauss(points)
    return 0.5 * (x + 1.0), 0.5 * w


def _line_crossings(start, delta, grid_lower, grid_spacing, count):
    """Parameters t (unclipped) where x(t) = start + t delta crosses node lines.

    ``count`` crossings from the first one after t = 0, in the direction of travel; a zero
    ``delta`` gives t = inf.
    """
    position = (start - grid_lower) / grid_spacing
    ahead = jnp.where(delta > 0, jnp.floor(position) + 1.0, jnp.ceil(position) - 1.0)
    sign = jnp.where(delta > 0, 1.0, -1.0)
    lines = ahead[..., None] + sign[..., None] * jnp.arange(count)
    safe = jnp.where(delta == 0, 1.0, delta)
    t = (grid_lower + lines * grid_spacing - start[..., None]) / safe[..., None]
    return jnp.where((delta == 0)[..., None], jnp.inf, t)


def _breaks(sources, delta, end, grid_lower, grid_spacing, crossings, pieces):
    """Piece ends in [0, end] along each edge: node-line crossings, or equal pieces."""
    if crossings is None:
        return jnp.linspace(0.0, 1.0, pieces + 1)[None, :] * end[:, None]
    tx = _line_crossings(sources[:, 0], delta[:, 0], grid_lower[0], grid_spacing[0], crossings)
    ty = _line_crossings(sources[:, 1], delta[:, 1], grid_lower[1], grid_spacing[1], crossings)
    inner = jnp.minimum(jnp.maximum(jnp.concatenate([tx, ty], axis=-1), 0.0), end[:, None])
    return jnp.concatenate(
        [jnp.zeros_like(end)[:, None], jnp.sort(inner, axis=-1), end[:, None]], axis=-1
    )


@functools.partial(jax.jit, static_argnames=("crossings", "pieces"))
def _edge_times(field, sources, delta, v0, center, radius, grid_lower, grid_spacing,
                crossings, pieces):
    """Exact times of the straight edges sources -> sources + delta.

    Args:
        sources: (B, 2) edge starts.
        delta: (B, 2) the edges' displacements.
        crossings: static count of node-line crossings per axis to split at (gridded
            fields), or None for ``pieces`` equal pieces.

    Returns:
        (time, feasible, entry): the time to the edge's end or to its entry into the ball,
        whether a heading keeping the particle on it exists throughout (at every quadrature
        point and piece end), and the fraction of the edge at which it enters the ball (1
        when it does not).
    """
    length = jnp.linalg.norm(delta, axis=-1)
    direction = delta / length[:, None]
    # First entry into the ball along the chord (the sources lie outside it).
    offset = sources - center
    a = jnp.sum(delta * delta, axis=-1)
    b = 2.0 * jnp.sum(offset * delta, axis=-1)
    c = jnp.sum(offset * offset, axis=-1) - radius**2
    disc = b * b - 4.0 * a * c
    entry = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / (2.0 * a)
    hits = (disc >= 0.0) & (entry >= 0.0) & (entry <= 1.0)
    end = jnp.where(hits, entry, 1.0)

    breaks = _breaks(sources, delta, end, grid_lower, grid_spacing, crossings, pieces)
    nodes, weights = _gauss_legendre(_GAUSS_POINTS)
    lo, hi = breaks[:, :-1], breaks[:, 1:]
    t = lo[..., None] + (hi - lo)[..., None] * nodes  # (B, P, G)
    t = jnp.concatenate([t.reshape(t.shape[0], -1), breaks], axis=-1)
    points = sources[:, None, :] + t[..., None] * delta[:, None, :]
    speed, ok = speed_along(field(points), direction[:, None, :], v0)
    n_quad = lo.shape[1] * len(nodes)
    inverse = 1.0 / jnp.where(ok, speed, 1.0)
    quad = inverse[:, :n_quad].reshape(lo.shape + (len(nodes),))
    time = length * jnp.sum((hi - lo) * jnp.sum(quad * weights, axis=-1), axis=-1)
    feasible = jnp.all(ok, axis=-1)
    return time, feasible, end


def lattice_axes(lower, upper, origin, spacing) -> tuple[np.ndarray, np.ndarray]:
    """Node coordinates origin + k * spacing inside the closed domain box, per axis."""
    axes = []
    for axis in range(2):
        first = math.ceil((lower[axis] - origin[axis]) / spacing - 1e-9)
        last = math.floor((upper[axis] - origin[axis]) / spacing + 1e-9)
        axes.append(origin[axis] + spacing * np.arange(first, last + 1))
    return axes[0], axes[1]


def _corridor_mask(x, y, spacing, reference, width) -> np.ndarray:
    """Nodes within ``width`` of the polyline ``reference`` (all nodes if it is None)."""
    if reference is None:
        return np.ones((len(x), len(y)), dtype=bool)
    reference = np.asarray(reference, dtype=np.float64)
    lengths = np.linalg.norm(np.diff(reference, axis=0), axis=1)
    samples = [reference[:1]]
    for a, b, length in zip(reference[:-1], reference[1:], lengths, strict=True):
        count = max(1, int(math.ceil(length / (0.25 * spacing))))
        s = np.linspace(0.0, 1.0, count + 1)[1:, None]
        samples.append(a + s * (b - a))
    samples = np.concatenate(samples)
    i = np.clip(np.rint((samples[:, 0] - x[0]) / spacing).astype(int), 0, len(x) - 1)
    j = np.clip(np.rint((samples[:, 1] - y[0]) / spacing).astype(int), 0, len(y) - 1)
    on_path = np.zeros((len(x), len(y)), dtype=bool)
    on_path[i, j] = True
    distance = scipy.ndimage.distance_transform_edt(~on_path) * spacing
    return distance <= width + 0.5 * spacing


def _crossing_count(field: Field, spacing: float) -> int | None:
    """Node-line crossings per axis of the longest edge (None: not a gridded field)."""
    if field.resolution() is None or not hasattr(field, "spacing"):
        return None
    grid_spacing = float(np.min(np.asarray(field.spacing, dtype=np.float64)))
    return int(math.ceil(3.0 * spacing / grid_spacing)) + 1


def solve_lattice(
    field: Field,
    lower,
    upper,
    start,
    target,
    radius: float,
    spacing: float,
    *,
    v0: float = 1.0,
    reference=None,
    width: float = math.inf,
    obstacles=(),
) -> LatticePath:
    """The fastest lattice path from ``start`` into the target ball.

    The lattice has ``start`` as a node and spacing ``spacing`` over the box
    [lower, upper]; with ``reference`` (a polyline) it holds only the nodes within
    ``width`` of it (a corridor for refinement). Nodes inside ``obstacles`` and edges that
    enter one (before they enter the ball) are left out.

    Returns:
        A ``LatticePath``.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    start, target = np.asarray(start, float), np.asarray(target, float)
    x, y = lattice_axes(lower, upper, start, spacing)
    mask = _corridor_mask(x, y, spacing, None if math.isinf(width) else reference, width)
    grid_x, grid_y = np.meshgrid(x, y, indexing="ij")
    inside_ball = np.hypot(grid_x - target[0], grid_y - target[1]) <= radius
    mask &= ~inside_ball
    mask &= obstacle_shapes.free_nodes(obstacles, x, y)
    i0 = int(np.argmin(np.abs(x - start[0])))
    j0 = int(np.argmin(np.abs(y - start[1])))
    mask[i0, j0] = True
    nx, ny = mask.shape
    compact = -np.ones((nx, ny), dtype=np.int64)
    compact[mask] = np.arange(int(mask.sum()))
    n_nodes = int(mask.sum())
    sink = n_nodes
    index_i, index_j = np.nonzero(mask)
    positions = np.stack([x[index_i], y[index_j]], axis=-1)

    grid_lower = jnp.asarray(getattr(field, "lower", np.zeros(2)), jnp.float32)
    grid_spacing = jnp.asarray(getattr(field, "spacing", np.ones(2)), jnp.float32)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    crossings = _crossing_count(field, spacing)
    per_edge = ((2 * crossings + 1) if crossings else _ANALYTIC_PIECES) * (_GAUSS_POINTS + 1)
    sources, destinations, deltas = [], [], []
    for di, dj in DIRECTIONS:
        ti, tj = index_i + di, index_j + dj
        in_box = (ti >= 0) & (ti < nx) & (tj >= 0) & (tj < ny)
        delta = np.array([di * spacing, dj * spacing])
        dest = np.full(n_nodes, -1, dtype=np.int64)
        dest[in_box] = compact[ti[in_box], tj[in_box]]
        # An edge to a node outside the corridor may still enter the ball first.
        keep = in_box & ((dest >= 0) | _passes_ball(positions, delta, target, radius))
        sources.append(np.nonzero(keep)[0])
        destinations.append(dest[keep])
        deltas.append(np.broadcast_to(delta, (int(keep.sum()), 2)))
    sources = np.concatenate(sources)
    destinations = np.concatenate(destinations)
    deltas = np.concatenate(deltas)
    total = sources.size
    chunk = min(max(256, _CHUNK_POINTS // per_edge), 1 << max(8, (total - 1).bit_length()))
    times = np.empty(total)
    feasible = np.empty(total, dtype=bool)
    entries = np.empty(total)
    for lo in range(0, total, chunk):
        count = min(chunk, total - lo)
        block_sources = np.zeros((chunk, 2))
        block_deltas = np.ones((chunk, 2)) * spacing
        block_sources[:count] = positions[sources[lo: lo + count]]
        block_deltas[:count] = deltas[lo: lo + count]
        time, ok, entry = _edge_times(
            field, f32(block_sources), f32(block_deltas), f32(v0), f32(target), f32(radius),
            grid_lower, grid_spacing, crossings, _ANALYTIC_PIECES,
        )
        times[lo: lo + count] = np.asarray(time, dtype=np.float64)[:count]
        feasible[lo: lo + count] = np.asarray(ok)[:count]
        entries[lo: lo + count] = np.asarray(entry, dtype=np.float64)[:count]
    if obstacles:
        starts = positions[sources]
        feasible &= ~obstacle_shapes.blocked_segments(obstacles, starts,
                                                     starts + entries[:, None] * deltas)
    keep = feasible & (times > 0) & np.isfinite(times)
    hits = keep & (entries < 1.0)
    normal = keep & ~hits & (destinations >= 0)
    rows, cols, costs = [sources[normal]], [destinations[normal]], [times[normal]]
    # Several edges of one node may enter the ball: keep the fastest (a sparse matrix would
    # add duplicates up).
    sink_edges = {}  # source -> (cost, entry point)
    for edge in np.nonzero(hits)[0][np.argsort(-times[hits])]:
        source = int(sources[edge])
        sink_edges[source] = (float(times[edge]),
                              positions[source] + entries[edge] * deltas[edge])
    if sink_edges:
        sources = np.fromiter(sink_edges, dtype=np.int64)
        rows.append(sources)
        cols.append(np.full(sources.size, sink))
        costs.append(np.array([sink_edges[s][0] for s in sources.tolist()]))
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    costs = np.concatenate(costs) if costs else np.zeros(0)
    graph = scipy.sparse.csr_matrix((costs, (rows, cols)), shape=(n_nodes + 1, n_nodes + 1))
    source = int(compact[i0, j0])
    distances, predecessors = csgraph.dijkstra(
        graph, directed=True, indices=source, return_predecessors=True
    )
    if not np.isfinite(distances[sink]):
        return LatticePath(math.inf, np.zeros((0, 2)), spacing, n_nodes, int(costs.size))
    nodes = [int(predecessors[sink])]
    while nodes[-1] != source:
        nodes.append(int(predecessors[nodes[-1]]))
    nodes = nodes[::-1]
    path = np.concatenate([positions[nodes], sink_edges[nodes[-1]][1][None]])
    path[0] = start
    return LatticePath(float(distances[sink]), path, spacing, n_nodes, int(costs.size))


def _passes_ball(positions, delta, center, radius) -> np.ndarray:
    """Whether the segments positions -> positions + delta meet the ball."""
    offset = positions - center
    along = np.clip(-(offset @ delta) / float(delta @ delta), 0.0, 1.0)
    nearest = offset + along[:, None] * delta
    return np.hypot(nearest[:, 0], nearest[:, 1]) <= radius


def node_values(field: Field, lower, upper, start, spacing) -> np.ndarray:
    """The field at every node of the lattice (for the NaN check), shape (nx, ny, 2)."""
    x, y = lattice_axes(np.asarray(lower, float), np.asarray(upper, float),
                        np.asarray(start, float), spacing)
    grid = np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)
    return np.asarray(field(jnp.asarray(grid, dtype=jnp.float32)))


def edge_times(field: Field, a, b, *, v0: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact times of arbitrary straight segments a -> b ((M, 2) each), no target ball.

    Returns:
        (times, feasible) as float64 and bool arrays (M,).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    delta = b - a
    longest = float(np.max(np.linalg.norm(delta, axis=1)))
    crossings = _crossing_count(field, longest / 3.0)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    far = f32(a[0] - 1e6)  # a ball nothing enters
    time, ok, _ = _edge_times(
        field, f32(a), f32(delta), f32(v0), far, f32(1.0),
        f32(getattr(field, "lower", np.zeros(2))), f32(getattr(field, "spacing", np.ones(2))),
        crossings, _ANALYTIC_PIECES,
    )
    return np.asarray(time, np.float64), np.asarray(ok)
