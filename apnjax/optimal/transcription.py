"""Direct transcription: the fastest path near a seed, as a continuous optimisation.

Two formulations live here; ``certified`` uses the second.

Heading shooting (``transcribe``): N piecewise-constant headings over equal intervals of
T / N, flown with RK4 substeps; T is shortened by continuation while damped minimum-norm
Gauss-Newton steps (Jacobian by ``jax.vjp`` through the flight) can still steer the end
point into the ball. Measured on grf4-I it cannot start: the lattice path's flight
headings, resampled to N = 100 ... 1600 intervals and flown open loop, end 3.3-4.3 away from
the target (a rough force makes nearby trajectories separate exponentially over T ~ 10), and
scipy's SLSQP on the same problem failed its line searches from every seed.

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

from apnjax import dynamics
from apnjax.fields import Field

MARGIN = 0.995


class Transcription(NamedTuple):
    """A transcription optimum (a claim until flown).

    Attributes:
        time: the optimised duration T (inf if SLSQP failed to end in the ball).
        headings: (N,) the headings psi held over each interval.
        success: whether SLSQP reported success.
        iterations: SLSQP iterations.
        message: SLSQP's message.
    """

    time: float
    headings: np.ndarray
    success: bool
    iterations: int
    message: str


def _end_point(field, psi, total, start, v0, substeps):
    """Where the flight of headings ``psi`` over ``total`` ends (no arrival test)."""
    h = total / (psi.shape[0] * substeps)
    directions = dynamics.heading(jnp.repeat(psi, substeps))

    def one_step(r, n):
        return dynamics.rk4_step(field, r, n, v0, h), None

    r, _ = jax.lax.scan(one_step, start, directions)
    return r


@functools.partial(jax.jit, static_argnames=("substeps",))
def _end_and_jacobian(field, psi, total, start, v0, substeps):
    """The end point (2,) and its Jacobian (2, N) with respect to the headings."""
    end, pullback = jax.vjp(lambda p: _end_point(field, p, total, start, v0, substeps), psi)
    rows = jax.vmap(lambda e: pullback(e)[0])(jnp.eye(2, dtype=end.dtype))
    return end, rows


def resample(headings, durations, intervals: int) -> tuple[np.ndarray, float]:
    """Piecewise headings of any durations as ``intervals`` equal ones (circular means)."""
    durations = np.asarray(durations, dtype=np.float64)
    total = float(durations.sum())
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    bounds = np.linspace(0.0, total, intervals + 1)
    vectors = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
    out = np.empty(intervals)
    for k in range(intervals):
        overlap = np.clip(np.minimum(edges[1:], bounds[k + 1]) - np.maximum(edges[:-1], bounds[k]),
                          0.0, None)
        mean = overlap @ vectors
        out[k] = math.atan2(mean[1], mean[0])
    return np.unwrap(out), total


def transcribe(field: Field, start, target, radius: float, seed_headings, seed_time: float,
               *, v0: float, substeps: int, max_evaluations: int = 160) -> Transcription:
    """Shortens T from the seed while the end point can still be steered into the ball.

    Continuation in T: each trial T (below the best feasible one; intervals rescaled) starts
    from the best headings and takes damped minimum-norm Gauss-Newton steps,
    psi += -J^T (J J^T + mu I)^{-1} (r(T) - aim), that bring the end point to the aim (the
    ball's point at ``MARGIN`` * radius towards the end point); the decrement grows after a
    success and halves after a failure, until it is below 1e-4 T or the evaluation budget is
    spent. Where no heading sequence near the best one reaches the ball, T is (locally)
    minimal. Shooting with SLSQP was tried first: on the GRF fields (bilinear, a kink in
    the force's slope at every node line) its line searches failed from every seed.

    Returns:
        A ``Transcription``; its time is only a claim until flown (inf if even the seed's
        duration could not be steered into the ball).
    """
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    start_, center = f32(start), np.asarray(target, dtype=np.float64)
    goal = MARGIN * radius
    evaluations = 0

    def steer(psi, total):
        """Damped Gauss-Newton into the ball; returns (headings, success)."""
        nonlocal evaluations
        mu = 1e-6
        end, jac = _end_and_jacobian(field, f32(psi), f32(total), start_, f32(v0), substeps)
        evaluations += 1
        end, jac = np.asarray(end, np.float64), np.asarray(jac, np.float64)
        for _ in range(8):
            gap = end - center
            distance = float(np.linalg.norm(gap))
            if distance <= goal:
                return psi, True
            residual = gap - goal * gap / distance
            normal = jac @ jac.T
            scale = float(np.trace(normal)) / 2.0 + 1e-30
            step = -jac.T @ np.linalg.solve(normal + mu * scale * np.eye(2), residual)
            largest = float(np.max(np.abs(step)))
            if largest > 0.5:
                step *= 0.5 / largest
            if evaluations >= max_evaluations:
                return psi, False
            trial = psi + step
            end1, jac1 = _end_and_jacobian(field, f32(trial), f32(total), start_, f32(v0),
                                           substeps)
            evaluations += 1
            end1, jac1 = np.asarray(end1, np.float64), np.asarray(jac1, np.float64)
            if np.linalg.norm(end1 - center) < distance:
                psi, end, jac, mu = trial, end1, jac1, mu * 0.1
            else:
                mu *= 100.0
        return psi, bool(np.linalg.norm(end - center) <= goal)

    psi, feasible = steer(np.asarray(seed_headings, dtype=np.float64), float(seed_time))
    if not feasible:
        return Transcription(math.inf, psi, False, evaluations, "the seed could not be steered "
                             "into the ball")
    best_time, best_psi = float(seed_time), psi
    decrement = 0.01 * best_time
    while decrement > 1e-4 * best_time and evaluations < max_evaluations:
        trial, ok = steer(best_psi, best_time - decrement)
        if ok:
            best_time, best_psi = best_time - decrement, trial
            decrement *= 1.5
        else:
            decrement *= 0.5
    message = "decrement below 1e-4 T" if decrement <= 1e-4 * best_time else "budget spent"
    return Transcription(best_time, best_psi, True, evaluations, message)


# ---------------------------------------------------------------------------------------
# Path-space transcription: the path itself is the unknown.

_PENALTY = 1e3  # weight of the infeasibility penalty (per unit length, in units of 1/v0)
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


def _segment_cost(field, a, b, v0, grid_lower, grid_spacing, crossings, pieces):
    """Smooth time of the segments a -> b with a penalty where no heading keeps to them."""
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
    return length * jnp.sum((hi - lo) * jnp.sum(integrand * weights, axis=-1), axis=-1)


def _polyline(offsets, angle, base, normals, center, radius):
    interior = base[1:-1] + offsets[:, None] * normals[1:-1]
    end = center + radius * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    return jnp.concatenate([base[:1], interior, end[None]])


@functools.partial(jax.jit, static_argnames=("crossings", "pieces"))
def _path_cost(x, field, base, normals, center, radius, v0, grid_lower, grid_spacing,
               crossings, pieces):
    path = _polyline(x[:-1], x[-1], base, normals, center, radius)
    return jnp.sum(_segment_cost(field, path[:-1], path[1:], v0, grid_lower, grid_spacing,
                                 crossings, pieces))


_path_cost_and_grad = jax.jit(jax.value_and_grad(_path_cost),
                              static_argnames=("crossings", "pieces"))


def _resample(path: np.ndarray, count: int) -> np.ndarray:
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=-1)


def _normals(path: np.ndarray) -> np.ndarray:
    tangent = np.gradient(path, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-30)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)


def optimise_path(field: Field, seed_path, target, radius: float, *, v0: float,
                  segments: int, rounds: int = 3, iterations: int = 400) -> PathTranscription:
    """The fastest polyline near ``seed_path`` (start first, end on the ball's boundary).

    The seed is resampled to ``segments`` equal segments; each interior vertex moves along
    the seed's normal there and the end slides on the ball's boundary. The cost is the time
    of the polyline flown along (the integral of dl / s with the lattice's quadrature: Gauss
    points between node lines), smoothed where a segment is nearly infeasible and penalised
    where it is; it is minimised by L-BFGS (jax gradients), then the optimum is taken as the
    next round's seed (new normals, new equal segments).

    Returns:
        A ``PathTranscription``; its time is only a claim until flown.
    """
    from scipy.optimize import minimize

    from apnjax.optimal.lattice import _crossing_count, edge_times

    center = np.asarray(target, dtype=np.float64)
    path = _resample(np.asarray(seed_path, dtype=np.float64), segments + 1)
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
        args = (field, f32(path), f32(normals), f32(center), f32(radius), f32(v0),
                grid_lower, grid_spacing, crossings, 2)

        def fun(x, args=args):
            value, grad = _path_cost_and_grad(f32(x), *args)
            return float(value), np.asarray(grad, dtype=np.float64)

        result = minimize(fun, x0, jac=True, method="L-BFGS-B",
                          options={"maxiter": iterations, "ftol": 1e-10, "gtol": 1e-8})
        total_iterations += int(result.nit)
        new = np.asarray(_polyline(f32(result.x[:-1]), f32(result.x[-1]), *args[1:5]),
                         dtype=np.float64)
        new[-1] = center + radius * (new[-1] - center) / np.linalg.norm(new[-1] - center)
        path = _resample(new, segments + 1)
        path[-1] = new[-1]
    time, feasible = edge_times(field, path[:-1], path[1:], v0=v0)
    total = float(np.sum(time)) if np.all(feasible) else math.inf
    return PathTranscription(total, path, total_iterations)
