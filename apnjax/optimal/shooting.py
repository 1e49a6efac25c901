"""Heading shooting: the fastest open-loop heading schedule near a seed, for any field f(r, t).

The unknowns are N piecewise-constant headings held over equal intervals of a total time T,
flown from the start at t = 0 through the field's own time. For a fixed T the headings that
bring the end point closest to the target are found by L-BFGS with gradients through the
RK4 flight (``jax.grad``); the optimum T* is the root of miss(T) = (closest distance) - R,
found by the secant method from the seed's time. It needs no static edge times, so it
certifies unsteady fields, where lattices and path transcriptions (which integrate a frozen
field) cannot.

Shooting is a local method seeded by another one's flight (HJ's): it refines a path, it
does not find one. On rough fields nearby trajectories separate exponentially and it cannot
start (measured on grf4-I, see ``apnjax.optimal.transcription``); on smooth flows over a few
crossing times it converges in a few secant steps. Its result is a claim until flown
(``apnjax.optimal.flight.fly_headings``, first entry into the ball).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import dynamics
from apnjax import obstacles as obstacle_shapes
from apnjax.fields import Field

# Headings and RK4 substeps per heading in the optimisation (the certificate flight takes
# its own, finer substeps).
INTERVALS = 100
_SUBSTEPS = 4
_PENALTY = 1e3  # weight of leaving the domain or coming near an obstacle (per length^2)
_CLEARANCE = 0.01  # kept from obstacles during the optimisation, in domain diagonals
_SECANT_STEPS = 10
_TOLERANCE = 1e-6  # |miss| at which the secant stops, relative to the radius


class ShootingSolution(NamedTuple):
    """A heading-shooting optimum (a claim until flown).

    Attributes:
        time: the total time T at which the closest end point lies on the ball's boundary
            (inf if no T tried reached the ball).
        headings: (INTERVALS,) the headings psi, each held for time / INTERVALS.
        miss: the closest end point's distance from the ball at ``time`` (<= 0: inside).
        evaluations: secant steps taken.
    """

    time: float
    headings: np.ndarray
    miss: float
    evaluations: int


def _flight(field, psi, total_time, start, v0, substeps):
    """End point and every substep's position of the open-loop heading schedule ``psi``."""
    h = total_time / (psi.shape[0] * substeps)

    def interval(carry, angle):
        direction = dynamics.heading(angle)

        def substep(state, _):
            r, t = state
            return (dynamics.rk4_step(field, r, direction, v0, h, t=t), t + h), r

        carry, points = jax.lax.scan(substep, carry, None, length=substeps)
        return carry, points

    (end, _), points = jax.lax.scan(interval, (start, jnp.zeros(())), psi)
    return end, points.reshape(-1, 2)


def _squared_miss(psi, total_time, field, start, center, v0, lower, upper, clearance,
                  obstacles, substeps):
    end, points = _flight(field, psi, total_time, start, v0, substeps)
    outside = jnp.maximum(lower - points, 0.0) + jnp.maximum(points - upper, 0.0)
    penalty = jnp.sum(outside**2)
    if obstacles:
        near = jnp.maximum(clearance - obstacle_shapes.signed_distance(obstacles, points), 0.0)
        penalty = penalty + jnp.sum(near**2)
    return jnp.sum((end - center) ** 2) + _PENALTY * penalty


_miss_and_grad = jax.jit(jax.value_and_grad(_squared_miss), static_argnames=("substeps",))


def _seed_headings(headings, durations, count) -> np.ndarray:
    """The seed flight's heading at the midpoints of ``count`` equal intervals of its time."""
    psi = np.unwrap(np.asarray(headings, dtype=np.float64))
    ends = np.cumsum(np.asarray(durations, dtype=np.float64))
    middles = ends - 0.5 * np.asarray(durations, dtype=np.float64)
    fractions = (np.arange(count) + 0.5) / count * ends[-1]
    return np.interp(fractions, middles, psi)


def shoot(field: Field, start, target, radius: float, seed_headings, seed_durations, *,
          v0: float, lower, upper, obstacles=()) -> ShootingSolution:
    """The fastest heading schedule near a seed flight.

    Args:
        field: any field (unsteady ones are flown in their own time from t = 0).
        start, target, radius: the start and the target ball.
        seed_headings, seed_durations: a flight that arrives (e.g. HJ's): its headings and
            substep durations; its total duration is the first T tried.
        v0: self-propulsion speed.
        lower, upper: the domain's corners; the optimisation penalises leaving it.
        obstacles: penalised within 1% of the domain diagonal.

    Returns:
        A ``ShootingSolution``.
    """
    from scipy.optimize import minimize

    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    clearance = _CLEARANCE * float(np.linalg.norm(upper - lower))
    fixed = (field, f32(start), f32(target), f32(v0), f32(lower), f32(upper), f32(clearance),
             tuple(obstacles))
    psi = _seed_headings(seed_headings, seed_durations, INTERVALS)

    def closest(total_time, psi):
        """The headings bringing the end point closest to the target in ``total_time``."""

        def fun(x):
            value, grad = _miss_and_grad(f32(x), f32(total_time), *fixed, substeps=_SUBSTEPS)
            return float(value), np.asarray(grad, dtype=np.float64)

        result = minimize(fun, psi, jac=True, method="L-BFGS-B",
                          options={"maxiter": 300, "ftol": 1e-14, "gtol": 1e-10})
        return math.sqrt(max(float(result.fun), 0.0)) - float(radius), result.x

    seed_time = float(np.sum(seed_durations))
    times = [seed_time, seed_time * 0.99]
    misses, schedules = [], []
    for total in times:
        miss, psi = closest(total, psi)
        misses.append(miss)
        schedules.append(psi)
    steps = 2
    while steps < _SECANT_STEPS and abs(misses[-1]) > _TOLERANCE * radius:
        slope = (misses[-1] - misses[-2]) / (times[-1] - times[-2])
        if not math.isfinite(slope) or slope >= 0:
            break  # the closest distance no longer falls with time: stop at the best
        total = times[-1] - misses[-1] / slope
        if total <= 0:
            break
        miss, psi = closest(total, schedules[-1])
        times.append(total)
        misses.append(miss)
        schedules.append(psi)
        steps += 1
    reaching = [i for i, miss in enumerate(misses) if miss <= _TOLERANCE * radius]
    if not reaching:
        return ShootingSolution(math.inf, schedules[0], min(misses), steps)
    best = min(reaching, key=lambda i: times[i])
    return ShootingSolution(times[best], schedules[best], misses[best], steps)


__all__ = ["INTERVALS", "ShootingSolution", "shoot"]
