"""Direct transcription: the fastest path near a seed, as a continuous optimisation.

Heading shooting (N piecewise-constant headings over T / N, the end point steered into the
ball by Gauss-Newton through the flight) was measured on grf4-I and cannot start: the
lattice path's headings, resampled to N = 100 ... 1600 intervals and flown open loop, end
3.3-4.3 away from the target (a rough force makes nearby trajectories separate exponentially
over T ~ 10), and scipy's SLSQP on the same problem failed its line searches from every seed.
So the path, not the headings, is the unknown.

Path-space transcription (``optimise_path``): the path itself is the unknown, a polyline of
M segments from the start to the ball's boundary; its time is the integral of dl / s along
it with the lattice's exact quadrature (s: the largest speed along the segment,
``planners.speed_along``), which is the minimum time to fly that path, so the minimum over
paths is T*. No open-loop flight enters the optimisation, so nothing diverges; the optimum
is certified by flying it with the polyline feedback (``flight.fly_polyline``).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import obstacles as obstacle_shapes
from apnjax.fields import Field
from apnjax.optimal.gap import resample_path

_PENALTY = 1e3  # weight of the infeasibility penalty (per unit length, in units of 1/v0)
# The path keeps this many (mean) segment lengths from every obstacle: the chord between two
# vertices on a curved surface dips in by (segment length)^2 / (8 curvature radius).
CLEARANCE = 0.05
_FLOOR = 1e-3  # the smallest discriminant / speed (in units of v0) the smooth cost allows


class PathTranscription(NamedTuple):
    """A path-space transcription optimum (a claim until flown).

    Attributes:
        time: the path's time, the integral of dl / s along it with the exact edge
            quadrature (inf if some segment is infeasible).
        path: (M + 1, 2) the optimised polyline from the start to the ball's boundary.
        iterations: L-BFGS iterations over all rounds.
    """

    time: float
    path: np.ndarray
    iterations: int


def _segment_cost(field, a, b, v0, grid_lower, grid_spacing, crossings, pieces, obstacles=(),
                  clearance=1.0):
    """Smooth time of the segments a -> b with a penalty where no heading keeps to them,
    and where they come closer than ``clearance`` to an obstacle."""
    from apnjax.optimal.lattice import _breaks, _gauss_legendre

    delta = b - a
    length = jnp.sqrt(jnp.sum(delta * delta, axis=-1) + 1e-20)
    direction = delta / length[:, None]
    breaks = _breaks(a, delta, jnp.ones(a.shape[0]), grid_lower, grid_spacing, crossings,
                     pieces)
    nodes, weights = _gauss_legendre(3)
    lo, hi = breaks[:, :-1], breaks[:, 1:]
    t = lo[..., None] + (hi - lo)[..., None] * nodes
    points = a[:, None, None, :] + t[..., None] * delta[:, None, None, :]
    f = field(points)
    e = direction[:, None, None, :]
    along = jnp.sum(f * e, axis=-1)
    cross = f[..., 0] * e[..., 1] - f[..., 1] * e[..., 0]
    disc = v0**2 - cross**2
    root = jnp.sqrt(jnp.maximum(disc, (_FLOOR * v0) ** 2))
    speed = along + root
    integrand = 1.0 / jnp.maximum(speed, _FLOOR * v0)
    violation = jnp.maximum(0.0, (_FLOOR * v0) ** 2 - disc) + jnp.maximum(
        0.0, 2 * _FLOOR * v0 - speed) * v0
    integrand = integrand + _PENALTY * violation / v0**3
    if obstacles:
        depth = jnp.maximum(0.0, clearance - obstacle_shapes.signed_distance(obstacles, points))
        integrand = integrand + _PENALTY * depth / (clearance * v0)
    return length * jnp.sum((hi - lo) * jnp.sum(integrand * weights, axis=-1), axis=-1)


def _polyline(offsets, angle, base, normals, center, radius):
    interior = base[1:-1] + offsets[:, None] * normals[1:-1]
    end = center + radius * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    return jnp.concatenate([base[:1], interior, end[None]])


@functools.partial(jax.jit, static_argnames=("crossings", "pieces"))
def _path_cost(x, field, base, normals, center, radius, v0, grid_lower, grid_spacing,
               crossings, pieces, obstacles=(), clearance=1.0):
    path = _polyline(x[:-1], x[-1], base, normals, center, radius)
    return jnp.sum(_segment_cost(field, path[:-1], path[1:], v0, grid_lower, grid_spacing,
                                 crossings, pieces, obstacles, clearance))


_path_cost_and_grad = jax.jit(jax.value_and_grad(_path_cost),
                              static_argnames=("crossings", "pieces"))


def _normals(path: np.ndarray) -> np.ndarray:
    tangent = np.gradient(path, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-30)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)


def optimise_path(field: Field, seed_path, target, radius: float, *, v0: float,
                  segments: int, rounds: int = 3, iterations: int = 400,
                  obstacles=()) -> PathTranscription:
    """The fastest polyline near ``seed_path`` (start first, end on the ball's boundary).

    The seed is resampled to ``segments`` equal segments; each interior vertex moves along
    the seed's normal there and the end slides on the ball's boundary. The cost is the time
    of the polyline flown along (the integral of dl / s with the lattice's quadrature: Gauss
    points between node lines), smoothed where a segment is nearly infeasible and penalised
    where it is; it is minimised by L-BFGS (jax gradients), then the optimum is taken as the
    next round's seed (new normals, new equal segments). With ``obstacles``, points of the
    path closer than ``CLEARANCE`` segment lengths to one are penalised, and a path whose
    segments enter one has time inf.

    Returns:
        A ``PathTranscription``; its time is only a claim until flown.
    """
    from scipy.optimize import minimize

    from apnjax.optimal.lattice import _crossing_count, edge_times

    center = np.asarray(target, dtype=np.float64)
    path = resample_path(np.asarray(seed_path, dtype=np.float64), segments + 1)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    grid_lower = f32(getattr(field, "lower", np.zeros(2)))
    grid_spacing = f32(getattr(field, "spacing", np.ones(2)))
    longest = 2.0 * float(np.max(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    crossings = _crossing_count(field, longest / 3.0)
    total_iterations = 0
    for _ in range(rounds):
        normals = _normals(path)
        end = path[-1] - center
        x0 = np.concatenate([np.zeros(segments - 1), [math.atan2(end[1], end[0])]])
        clearance = CLEARANCE * float(np.mean(np.linalg.norm(np.diff(path, axis=0), axis=1)))
        args = (field, f32(path), f32(normals), f32(center), f32(radius), f32(v0),
                grid_lower, grid_spacing, crossings, 2, tuple(obstacles), f32(clearance))

        def fun(x, args=args):
            value, grad = _path_cost_and_grad(f32(x), *args)
            return float(value), np.asarray(grad, dtype=np.float64)

        result = minimize(fun, x0, jac=True, method="L-BFGS-B",
                          options={"maxiter": iterations, "ftol": 1e-10, "gtol": 1e-8})
        total_iterations += int(result.nit)
        new = np.asarray(_polyline(f32(result.x[:-1]), f32(result.x[-1]), *args[1:5]),
                         dtype=np.float64)
        new[-1] = center + radius * (new[-1] - center) / np.linalg.norm(new[-1] - center)
        path = resample_path(new, segments + 1)
        path[-1] = new[-1]
    time, feasible = edge_times(field, path[:-1], path[1:], v0=v0)
    if obstacles:
        feasible = feasible & ~obstacle_shapes.blocked_segments(obstacles, path[:-1], path[1:])
    total = float(np.sum(time)) if np.all(feasible) else math.inf
    return PathTranscription(total, path, total_iterations)
