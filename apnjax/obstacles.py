"""Solid obstacles: regions a particle may not enter.

An obstacle ends an episode the way the domain's boundary does (the same penalty), and the
optimum solvers route around it. Obstacles are frozen dataclasses registered as JAX pytrees:
their numbers (centres, radii, vertices) are leaves, so they pass through ``jit`` and ``vmap``
and can be swept. Pass them as a tuple: ``EnvParams(obstacles=(disc(...), box(...)))`` and
``optimal.certified(..., obstacles=(...))``.

Every obstacle answers two questions, for single points or batches:
    ``signed_distance(r)``: the distance from ``r`` to the obstacle's surface, negative
        inside (exact for every shape, so a path can keep a clearance).
    ``entry(a, b)``: whether the straight segment a -> b enters the obstacle, and the
        fraction t in [0, 1] of the segment at which it first does (1 if it does not).

Constructors:
    disc(center, radius): a disc.
    box(lower, upper): an axis-aligned rectangle with corners lower = (x_min, y_min) and
        upper = (x_max, y_max).
    polygon(vertices): a simple polygon, vertices (n >= 3, 2) in either orientation.
    mask(occupied, x, y): the solid part of a regular grid (e.g. from an image or a CFD
        mesh): a boolean array over its nodes.

Collisions are judged on the chord of each integrator substep, so a substep that only grazes
a corner of an obstacle between its two ends, on a curved piece of path, can be missed; the
error is second order in the substep (the chord's distance from the curve).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.ndimage import map_coordinates

from apnjax import _checks
from apnjax._pytree import pytree_dataclass

Array = jax.Array


class Obstacle:
    """Base class of all obstacles."""

    def signed_distance(self, r: Array) -> Array:
        """Distance from ``r`` (..., 2) to the surface, negative inside: shape (...)."""
        raise NotImplementedError

    def entry(self, a: Array, b: Array) -> tuple[Array, Array]:
        """(hit, fraction) of the segment a -> b (each (..., 2)) entering the obstacle."""
        raise NotImplementedError

    def contains(self, r: Array) -> Array:
        """Whether ``r`` lies inside the obstacle or on its surface."""
        return self.signed_distance(r) <= 0.0


def _as_points(value) -> Array:
    return jnp.asarray(value, dtype=jnp.float32)


def _cross(u: Array, v: Array) -> Array:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _segment_hits(a: Array, b: Array, p: Array, q: Array) -> Array:
    """Fractions t along a -> b where it crosses the segments p -> q (inf where it does
    not); a, b (..., 2) against p, q (E, 2) gives (..., E)."""
    chord = (b - a)[..., None, :]
    edge = q - p
    offset = p - a[..., None, :]
    denominator = _cross(chord, edge)
    safe = jnp.where(denominator == 0.0, 1.0, denominator)
    t = _cross(offset, edge) / safe
    u = _cross(offset, chord) / safe
    crosses = (denominator != 0.0) & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)
    return jnp.where(crosses, t, jnp.inf)


@pytree_dataclass
class Disc(Obstacle):
    """A disc.

    Attributes:
        center: (x, y) of the centre.
        radius: its radius (> 0).
    """

    center: Any
    radius: Any

    def __post_init__(self):
        _checks.finite("disc center", self.center)
        center = _checks.concrete(self.center)
        if center is not None and center.shape != (2,):
            raise ValueError(f"disc center must be a point (x, y), got {self.center!r}")
        _checks.positive("disc radius", self.radius)

    def signed_distance(self, r: Array) -> Array:
        offset = jnp.asarray(r) - _as_points(self.center)
        return jnp.sqrt(jnp.sum(offset * offset, axis=-1)) - self.radius

    def entry(self, a: Array, b: Array) -> tuple[Array, Array]:
        chord = b - a
        offset = a - _as_points(self.center)
        quadratic = jnp.maximum(jnp.sum(chord * chord, axis=-1), 1e-30)
        linear = 2.0 * jnp.sum(offset * chord, axis=-1)
        constant = jnp.sum(offset * offset, axis=-1) - self.radius**2
        discriminant = linear * linear - 4.0 * quadratic * constant
        t = (-linear - jnp.sqrt(jnp.maximum(discriminant, 0.0))) / (2.0 * quadratic)
        t = jnp.where(constant <= 0.0, 0.0, t)
        hit = (discriminant >= 0.0) & (t <= 1.0) & ((t >= 0.0) | (constant <= 0.0))
        return hit, jnp.where(hit, jnp.clip(t, 0.0, 1.0), 1.0)


@pytree_dataclass
class Box(Obstacle):
    """An axis-aligned rectangle.

    Attributes:
        lower: (x_min, y_min).
        upper: (x_max, y_max), each above ``lower``.
    """

    lower: Any
    upper: Any

    def __post_init__(self):
        _checks.finite("box lower", self.lower)
        _checks.finite("box upper", self.upper)
        lower, upper = _checks.concrete(self.lower), _checks.concrete(self.upper)
        if lower is not None and upper is not None:
            if lower.shape != (2,) or upper.shape != (2,) or not np.all(upper > lower):
                raise ValueError(
                    "box needs lower = (x_min, y_min) and upper = (x_max, y_max) with "
                    f"x_max > x_min and y_max > y_min, got lower={self.lower!r}, "
                    f"upper={self.upper!r}"
                )

    def signed_distance(self, r: Array) -> Array:
        lower, upper = _as_points(self.lower), _as_points(self.upper)
        half = 0.5 * (upper - lower)
        q = jnp.abs(jnp.asarray(r) - 0.5 * (upper + lower)) - half
        outside = jnp.sqrt(jnp.sum(jnp.maximum(q, 0.0) ** 2, axis=-1))
        return outside + jnp.minimum(jnp.max(q, axis=-1), 0.0)

    def entry(self, a: Array, b: Array) -> tuple[Array, Array]:
        # The slab method: the segment is inside both axis slabs for t in [t_in, t_out].
        lower, upper = _as_points(self.lower), _as_points(self.upper)
        chord = b - a
        safe = jnp.where(chord == 0.0, 1.0, chord)
        t_lower, t_upper = (lower - a) / safe, (upper - a) / safe
        within = (a >= lower) & (a <= upper)  # a parallel chord must lie inside the slab
        near = jnp.where(chord == 0.0, jnp.where(within, -jnp.inf, jnp.inf),
                         jnp.minimum(t_lower, t_upper))
        far = jnp.where(chord == 0.0, jnp.where(within, jnp.inf, -jnp.inf),
                        jnp.maximum(t_lower, t_upper))
        t_in, t_out = jnp.max(near, axis=-1), jnp.min(far, axis=-1)
        hit = (t_in <= t_out) & (t_in <= 1.0) & (t_out >= 0.0)
        return hit, jnp.where(hit, jnp.clip(t_in, 0.0, 1.0), 1.0)


@pytree_dataclass
class Polygon(Obstacle):
    """A simple polygon (its edges do not cross; not checked).

    Attributes:
        vertices: (n, 2), n >= 3, in either orientation; the last joins the first.
    """

    vertices: Any

    def __post_init__(self):
        vertices = _checks.concrete(self.vertices)
        if vertices is None:
            return
        if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 3:
            raise ValueError(f"polygon vertices must have shape (n >= 3, 2), got "
                             f"{vertices.shape}")
        _checks.finite("polygon vertices", vertices)
        area = 0.5 * np.sum(vertices[:, 0] * np.roll(vertices[:, 1], -1)
                            - np.roll(vertices[:, 0], -1) * vertices[:, 1])
        if not abs(area) > 0.0:
            raise ValueError("polygon vertices enclose no area (they lie on one line)")

    def _edges(self) -> tuple[Array, Array]:
        p = _as_points(self.vertices)
        return p, jnp.roll(p, -1, axis=0)

    def signed_distance(self, r: Array) -> Array:
        r = jnp.asarray(r)[..., None, :]
        p, q = self._edges()
        edge = q - p
        w = r - p
        along = jnp.clip(jnp.sum(w * edge, axis=-1) / jnp.sum(edge * edge, axis=-1), 0.0, 1.0)
        nearest = w - along[..., None] * edge
        distance = jnp.sqrt(jnp.min(jnp.sum(nearest * nearest, axis=-1), axis=-1))
        # Inside where a ray towards +x crosses an odd number of edges.
        y = r[..., 1]
        straddles = (p[:, 1] > y) != (q[:, 1] > y)
        safe = jnp.where(edge[:, 1] == 0.0, 1.0, edge[:, 1])
        x_cross = p[:, 0] + (y - p[:, 1]) * edge[:, 0] / safe
        crossings = jnp.sum(straddles & (r[..., 0] < x_cross), axis=-1)
        return jnp.where(crossings % 2 == 1, -distance, distance)

    def entry(self, a: Array, b: Array) -> tuple[Array, Array]:
        p, q = self._edges()
        first = jnp.min(_segment_hits(a, b, p, q), axis=-1)
        starts_inside = self.signed_distance(a) <= 0.0
        t = jnp.where(starts_inside, 0.0, first)
        hit = starts_inside | jnp.isfinite(first)
        return hit, jnp.where(hit, t, 1.0)


# Sphere-tracing iterations of a mask's segment entry, and the bound on how much faster than
# the true distance the bilinear signed distance may fall along a line (its gradient's norm
# is at most sqrt(2) where the nodes hold a 1-Lipschitz function).
_TRACE_STEPS = 48
_LIPSCHITZ = math.sqrt(2.0)


@pytree_dataclass
class Mask(Obstacle):
    """The solid region of a regular grid, through its signed distance.

    The nodes hold the signed distance to the boundary between solid and free nodes (half a
    node spacing from each), and between nodes it is interpolated bilinearly; the obstacle
    is where that is <= 0. A segment's entry is found by sphere tracing on it, so features
    thinner than a node spacing may be missed.

    Attributes:
        distance: (nx, ny) signed distance at the nodes (negative in the solid).
        lower: (x, y) of node (0, 0).
        spacing: (hx, hy) node spacings.
    """

    distance: Any
    lower: Any
    spacing: Any

    def _interpolate(self, r: Array) -> Array:
        index = (jnp.asarray(r) - _as_points(self.lower)) / _as_points(self.spacing)
        flat = index.reshape(-1, 2)
        values = map_coordinates(jnp.asarray(self.distance), [flat[:, 0], flat[:, 1]], order=1,
                                 mode="nearest")
        return values.reshape(index.shape[:-1])

    def signed_distance(self, r: Array) -> Array:
        return self._interpolate(r)

    def entry(self, a: Array, b: Array) -> tuple[Array, Array]:
        chord = b - a
        length = jnp.maximum(jnp.sqrt(jnp.sum(chord * chord, axis=-1)), 1e-30)

        def march(t, _):
            d = self._interpolate(a + t[..., None] * chord)
            return jnp.minimum(t + jnp.maximum(d, 0.0) / (_LIPSCHITZ * length), 1.0), None

        t, _ = jax.lax.scan(march, jnp.zeros(a.shape[:-1], a.dtype), None, length=_TRACE_STEPS)
        tolerance = 1e-4 * jnp.min(_as_points(self.spacing))
        hit = (self._interpolate(a + t[..., None] * chord) <= tolerance) & (t < 1.0) \
            | (self._interpolate(b) <= 0.0)
        return hit, jnp.where(hit, t, 1.0)


def disc(center, radius) -> Disc:
    """A disc of ``radius`` around ``center`` = (x, y)."""
    return Disc(center=center, radius=radius)


def box(lower, upper) -> Box:
    """The rectangle lower = (x_min, y_min) to upper = (x_max, y_max)."""
    return Box(lower=lower, upper=upper)


def polygon(vertices) -> Polygon:
    """The simple polygon with ``vertices`` (n >= 3, 2)."""
    return Polygon(vertices=np.asarray(vertices, dtype=np.float64)
                   if _checks.concrete(vertices) is not None else vertices)


def mask(occupied, x, y) -> Mask:
    """The solid nodes ``occupied`` (bool, (len(x), len(y)), "ij" order) of the regular grid
    with node coordinates ``x`` and ``y`` (increasing, evenly spaced) as one obstacle."""
    import scipy.ndimage

    occupied = np.asarray(occupied, dtype=bool)
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.ndim != 1 or y.ndim != 1 or occupied.shape != (len(x), len(y)):
        raise ValueError(f"mask occupied must have shape (len(x), len(y)) = ({len(np.ravel(x))}, "
                         f"{len(np.ravel(y))}), got {occupied.shape}")
    spacing = []
    for name, axis in (("x", x), ("y", y)):
        steps = np.diff(axis)
        if len(axis) < 2 or not np.all(steps > 0) or not np.allclose(steps, steps[0], rtol=1e-6):
            raise ValueError(f"mask {name} must be at least 2 increasing, evenly spaced "
                             "coordinates")
        spacing.append(float(steps[0]))
    if not occupied.any():
        raise ValueError("mask occupied holds no solid node")
    outside = scipy.ndimage.distance_transform_edt(~occupied, sampling=spacing)
    inside = scipy.ndimage.distance_transform_edt(occupied, sampling=spacing)
    half = 0.5 * min(spacing)
    distance = np.where(occupied, half - inside, outside - half)
    return Mask(distance=distance, lower=(float(x[0]), float(y[0])), spacing=tuple(spacing))


def check(obstacles) -> tuple[Obstacle, ...]:
    """Returns ``obstacles`` as a tuple, raising ``TypeError`` for anything else."""
    if isinstance(obstacles, Obstacle):
        raise TypeError("obstacles must be a tuple of obstacles, e.g. (obstacles.disc(...),); "
                        "got a single obstacle")
    try:
        items = tuple(obstacles)
    except TypeError:
        raise TypeError(f"obstacles must be a tuple of apnjax.obstacles, got {obstacles!r}") \
            from None
    for item in items:
        if not isinstance(item, Obstacle):
            raise TypeError(f"obstacles must hold apnjax.obstacles (disc, box, polygon), got "
                            f"{item!r}")
    return items


def check_outside(name: str, point, obstacles) -> None:
    """Raises ``ValueError`` if the concrete 2-vector ``point`` lies inside an obstacle."""
    p = _checks.concrete(point)
    if p is None or p.shape != (2,):
        return
    for obstacle in obstacles:
        if not all(_checks.concrete(leaf) is not None for leaf in jax.tree.leaves(obstacle)):
            continue
        # Concrete leaves may be unflattened inside a trace (vmap's in_axes=None): evaluate
        # on the host, never as traced operations.
        with jax.ensure_compile_time_eval():
            inside = bool(obstacle.contains(jnp.asarray(p, dtype=jnp.float32)))
        if inside:
            raise ValueError(f"{name} = ({p[0]:g}, {p[1]:g}) lies inside the obstacle "
                             f"{obstacle!r}: it must lie outside every obstacle")


def signed_distance(obstacles, r: Array) -> Array:
    """The distance from ``r`` to the nearest obstacle's surface (negative inside one); inf
    without obstacles."""
    r = jnp.asarray(r)
    distance = jnp.full(r.shape[:-1], jnp.inf, dtype=r.dtype)
    for obstacle in obstacles:
        distance = jnp.minimum(distance, obstacle.signed_distance(r))
    return distance


def first_entry(obstacles, a: Array, b: Array) -> tuple[Array, Array]:
    """Whether the segment a -> b enters any of ``obstacles``, and the fraction of the
    segment at which it first does (1 if none is entered)."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    hit = jnp.zeros(a.shape[:-1], dtype=bool)
    fraction = jnp.ones(a.shape[:-1], dtype=a.dtype)
    for obstacle in obstacles:
        hits, t = obstacle.entry(a, b)
        fraction = jnp.where(hits, jnp.minimum(fraction, t), fraction)
        hit = hit | hits
    return hit, fraction


@jax.jit
def _segments_enter(obstacles, a, b):
    return first_entry(obstacles, a, b)[0]


def blocked_segments(obstacles, a, b, chunk: int = 1 << 18) -> np.ndarray:
    """Whether each segment a -> b ((M, 2) NumPy arrays) enters one of ``obstacles``: a
    NumPy bool array (M,), computed in padded chunks (one compilation per chunk size)."""
    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    blocked = np.zeros(len(a), dtype=bool)
    if not obstacles or not len(a):
        return blocked
    chunk = min(chunk, 1 << max(8, (len(a) - 1).bit_length()))
    obstacles = tuple(obstacles)
    for lo in range(0, len(a), chunk):
        count = min(chunk, len(a) - lo)
        starts, ends = np.zeros((chunk, 2), np.float32), np.zeros((chunk, 2), np.float32)
        starts[:count], ends[:count] = a[lo: lo + count], b[lo: lo + count]
        blocked[lo: lo + count] = np.asarray(_segments_enter(obstacles, starts, ends))[:count]
    return blocked


def free_nodes(obstacles, x, y) -> np.ndarray:
    """Which nodes of the grid ``x`` x ``y`` (1-D coordinates, "ij" order) lie outside every
    obstacle: a NumPy bool array (len(x), len(y))."""
    if not obstacles:
        return np.ones((len(x), len(y)), dtype=bool)
    nodes = np.stack(np.meshgrid(np.asarray(x), np.asarray(y), indexing="ij"), axis=-1)
    return np.asarray(signed_distance(tuple(obstacles), jnp.asarray(nodes, jnp.float32))) > 0.0
