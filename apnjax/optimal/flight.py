"""Certificate flights: a path or a heading sequence flown in the true field.

A claimed optimum is trusted only when it is flown: the particle integrates
dr/dt = v0 n + f(r, t) from t = 0 with ``apnjax.dynamics.rk4_step``, the heading held over
each substep, substeps short enough to resolve the field (``flight_step``), and the arrival
is the first entry into the target ball (``apnjax.dynamics.first_entry``). A flight that
leaves the domain, enters an obstacle or runs out of time does not arrive.

    fly_polyline: feedback that keeps the particle on a polyline (a lattice path): the
        heading whose total velocity points along the current segment, plus a cross-track
        correction.
    fly_headings: open loop, piecewise-constant headings over equal intervals (direct
        transcription, exact solutions).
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
from apnjax.baselines.planners import speed_along
from apnjax.fields import Field

# Flight substeps move at most this many node spacings of a gridded field at v0 + max |f|:
# half of ``dynamics.NODES_PER_SUBSTEP``.
FLIGHT_NODES_PER_SUBSTEP = 0.5 * dynamics.NODES_PER_SUBSTEP
# Analytic fields: substeps of this fraction of the domain diagonal's crossing time.
_ANALYTIC_FRACTION = 2.5e-4
# The cross-track error is corrected over this many substeps' travel.
_CORRECTION_SUBSTEPS = 4.0
_BLOCK = 1024


class Flight(NamedTuple):
    """A flown path.

    Attributes:
        time: time of first entry into the target ball (inf if it did not arrive).
        arrived: whether it entered the ball.
        path: (n, 2) the start and the position after each substep, ending at the entry
            point (or where the flight stopped).
        headings: (n - 1,) the heading psi (radians) held over each substep.
        durations: (n - 1,) each substep's duration.
    """

    time: float
    arrived: bool
    path: np.ndarray
    headings: np.ndarray
    durations: np.ndarray


def flight_step(field: Field, lower, upper, v0: float, fastest: float) -> float:
    """The longest flight substep for ``field``.

    Gridded fields: ``FLIGHT_NODES_PER_SUBSTEP`` node spacings at v0 + max |f|. Analytic
    fields (and callables): ``_ANALYTIC_FRACTION`` of the time the domain diagonal takes at
    v0 + ``fastest`` (the largest |f| seen on the lattice nodes).
    """
    resolution = field.resolution()
    if resolution is not None:
        return FLIGHT_NODES_PER_SUBSTEP * resolution.spacing / (v0 + resolution.max_speed)
    diagonal = float(np.linalg.norm(np.asarray(upper) - np.asarray(lower)))
    return _ANALYTIC_FRACTION * diagonal / (v0 + fastest)


def _steps(duration: float, h: float) -> int:
    return _BLOCK * math.ceil((duration / h + 16) / _BLOCK)


def _outside(r, lower, upper):
    return jnp.any((r < lower) | (r > upper))


def stopped(r, r1, lower, upper, obstacles=()):
    """Whether the substep r -> r1 ends outside the box [lower, upper] or enters one of
    ``obstacles``: where every certificate flight stops without arriving."""
    blocked, _ = obstacle_shapes.first_entry(obstacles, r, r1)
    return _outside(r1, lower, upper) | blocked


@functools.partial(jax.jit, static_argnames=("n_steps",))
def _fly_polyline(field, waypoints, n_segments, lower, upper, center, radius, v0, h, n_steps,
                  obstacles=()):
    correction = _CORRECTION_SUBSTEPS * h * v0

    def control(r, k, t):
        a, b = waypoints[k], waypoints[k + 1]
        e = (b - a) / jnp.maximum(jnp.linalg.norm(b - a), 1e-30)
        perp = jnp.stack([-e[1], e[0]])
        cross = jnp.dot(r - a, perp)
        aim = e - jnp.clip(cross / correction, -1.0, 1.0) * perp
        aim = aim / jnp.linalg.norm(aim)
        f = dynamics.drift(field, r, t)
        s, ok = speed_along(f, aim, v0)
        s_e, ok_e = speed_along(f, e, v0)
        n = jnp.where(ok, (s * aim - f) / v0, (s_e * e - f) / v0)
        # No heading keeps it on course: push against the cross flow.
        against = -jnp.dot(f, perp) * perp + 1e-30 * e
        fallback = against / jnp.linalg.norm(against)
        n = jnp.where(ok | ok_e, n, fallback)
        return n / jnp.linalg.norm(n), e, b

    def one_step(carry, _):
        r, k, steps, partial, done, arrived = carry
        t = steps * h + partial
        # The heading is chosen for the field half a substep ahead (predicted with the
        # heading chosen at r), so that holding it keeps the particle on course to second
        # order.
        n, e, b = control(r, k, t)
        n, _, _ = control(r + 0.5 * h * dynamics.velocity(field, r, n, v0, t), k, t + 0.5 * h)
        u0 = dynamics.velocity(field, r, n, v0, t)
        r1 = dynamics.rk4_step(field, r, n, v0, h, u0, t)
        last = k == n_segments - 1
        before, after = jnp.dot(r - b, e), jnp.dot(r1 - b, e)
        passes = (~last) & (after >= 0.0)
        fraction = jnp.where(
            passes, jnp.clip(-before / jnp.maximum(after - before, 1e-30), 0.0, 1.0), 1.0
        )
        # A waypoint passed within the substep ends the substep there.
        h_taken = fraction * h
        r1, _, hit, entry, point = dynamics.move_into_ball(field, r, n, v0, h_taken, center,
                                                           radius, u0, t=t)
        live = ~done
        new_r = jnp.where(hit, point, r1)
        full = live & ~hit & ~passes
        steps = steps + full.astype(jnp.int32)
        partial = partial + jnp.where(live & ~full, entry * h_taken, 0.0)
        out = stopped(r, new_r, lower, upper, obstacles) & ~hit
        carry = (
            jnp.where(live, new_r, r),
            jnp.where(live & passes & ~hit, k + 1, k),
            steps,
            partial,
            done | hit | out,
            arrived | (live & hit),
        )
        return carry, (carry[0], jnp.arctan2(n[1], n[0]), jnp.where(live, entry * h_taken, -1.0))

    initial = (waypoints[0], jnp.int32(0), jnp.int32(0), jnp.float32(0.0), jnp.bool_(False),
               jnp.bool_(False))
    (r, _, steps, partial, done, arrived), (positions, headings, durations) = jax.lax.scan(
        one_step, initial, None, length=n_steps
    )
    return positions, headings, durations, steps, partial, arrived


def _finish(start, positions, headings, durations, arrived, time) -> Flight:
    durations = np.asarray(durations, dtype=np.float64)
    count = int(np.count_nonzero(durations >= 0))
    positions = np.concatenate([np.asarray(start, np.float64)[None],
                                np.asarray(positions, np.float64)[:count]])
    return Flight(
        time=float(time) if bool(arrived) else math.inf,
        arrived=bool(arrived),
        path=positions,
        headings=np.asarray(headings, dtype=np.float64)[:count],
        durations=durations[:count],
    )


def fly_polyline(field: Field, waypoints, lower, upper, center, radius: float, *, v0: float,
                 h: float, max_time: float, obstacles=()) -> Flight:
    """Flies the polyline ``waypoints`` (first point: the start) in the true field.

    The heading makes the total velocity point along the current segment, corrected towards
    the segment's line when the particle is off it; a segment ends when the particle passes
    the line through its end normal to it (the substep is cut there and integrated anew),
    except the last, which it follows until it enters the ball. A substep whose chord
    enters one of ``obstacles`` ends the flight there (it does not arrive).

    Returns:
        A ``Flight``.
    """
    waypoints = np.asarray(waypoints, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(waypoints, axis=0), axis=1) > 1e-9])
    waypoints = waypoints[keep]
    if len(waypoints) < 2:
        raise ValueError("a polyline needs two distinct points")
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    n_steps = _steps(max_time, h) + _BLOCK * math.ceil(len(waypoints) / _BLOCK)
    positions, headings, durations, steps, partial, arrived = _fly_polyline(
        field, f32(waypoints), jnp.int32(len(waypoints) - 1), f32(lower), f32(upper),
        f32(center), f32(radius), f32(v0), f32(h), n_steps, tuple(obstacles),
    )
    time = int(steps) * float(np.float32(h)) + float(partial)
    return _finish(waypoints[0], positions, headings, durations, arrived, time)


@functools.partial(jax.jit, static_argnames=("substeps",))
def _fly_headings(field, psi, total_time, start, lower, upper, center, radius, v0, substeps,
                  obstacles=()):
    h = total_time / (psi.shape[0] * substeps)
    directions = dynamics.heading(jnp.repeat(psi, substeps))

    def one_step(carry, n):
        r, time, done, arrived = carry
        r1, _, hit, entry, point = dynamics.move_into_ball(field, r, n, v0, h, center, radius,
                                                           t=time * h)
        live = ~done
        new_r = jnp.where(hit, point, r1)
        out = stopped(r, new_r, lower, upper, obstacles) & ~hit
        carry = (
            jnp.where(live, new_r, r),
            time + jnp.where(live, jnp.where(hit, entry, 1.0), 0.0),
            done | hit | out,
            arrived | (live & hit),
        )
        return carry, (carry[0], jnp.where(live, jnp.where(hit, entry, 1.0) * h, -1.0))

    initial = (start, jnp.float32(0.0), jnp.bool_(False), jnp.bool_(False))
    (r, steps, done, arrived), (positions, durations) = jax.lax.scan(
        one_step, initial, directions
    )
    return positions, durations, steps, arrived


def fly_headings(field: Field, psi, total_time: float, start, lower, upper, center,
                 radius: float, *, v0: float, substeps: int, obstacles=()) -> Flight:
    """Flies the headings ``psi`` (N,), each held for total_time / N, open loop.

    Each interval is integrated in ``substeps`` RK4 substeps; the flight ends at the first
    entry into the ball (it may arrive before ``total_time``) or when it leaves the domain or
    enters one of ``obstacles``.

    Returns:
        A ``Flight`` (its headings per substep).
    """
    psi = np.asarray(psi, dtype=np.float64)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    positions, durations, steps, arrived = _fly_headings(
        field, f32(psi), f32(total_time), f32(start), f32(lower), f32(upper), f32(center),
        f32(radius), f32(v0), int(substeps), tuple(obstacles),
    )
    h = float(total_time) / (len(psi) * int(substeps))
    headings = np.repeat(psi, int(substeps))
    return _finish(start, positions, headings, durations, arrived, float(steps) * h)
