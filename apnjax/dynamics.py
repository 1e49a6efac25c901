"""The equation of motion dr/dt = v0 n(psi) + f(r, t), its integrators and exact arrival.

This is the single definition of the dynamics: the environment, the optimal-path solvers and
the classical baselines all integrate through it. All functions are pure and work on one
particle; ``vmap`` them for many. Each takes the time ``t`` at the start of the step (default
0), which only unsteady fields read: for a steady field it is dead code.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from apnjax.fields import Field

Array = jax.Array

INTEGRATORS = ("rk4", "euler")

# The longest RK4 substep through a gridded field moves the particle this many node spacings
# at the field's top speed (v0 + max |f|). Measured on the four GRF presets against flights
# of 2048 substeps a step (benchmarks/integration_accuracy.py, BENCHMARKS.md): 200 random
# steps end within 4e-4 of the reference up to 4.1 spacings a substep, and 0.26 away at 5.4
# (grf2-I) to 3 at 37 (one substep of grf4-I): the bilinear force is stiff inside a cell.
# 3 is 1.4x below the largest move measured to pass (4.1) and 1.8x below the first to fail.
NODES_PER_SUBSTEP = 3.0


def heading(psi: Array) -> Array:
    """The unit vector n(psi) = (cos psi, sin psi); shape (..., 2)."""
    return jnp.stack([jnp.cos(psi), jnp.sin(psi)], axis=-1)


def drift(field: Field, r: Array, t=0.0) -> Array:
    """The field's part of the velocity, f(r, t); a steady field is called without ``t``
    (so that fields written as ``__call__(self, r)`` keep working)."""
    return field(r) if field.steady else field(r, t)


def velocity(field: Field, r: Array, direction: Array, v0, t=0.0) -> Array:
    """The particle velocity dr/dt = v0 n + f(r, t).

    Args:
        field: the external field.
        r: position, shape (2,).
        direction: unit heading vector n, shape (2,).
        v0: self-propulsion speed.
        t: the time (read by unsteady fields only).

    Returns:
        The velocity, shape (2,).
    """
    return v0 * direction + drift(field, r, t)


def euler_step(field: Field, r: Array, direction: Array, v0, h, k1=None, t=0.0) -> Array:
    """One explicit Euler step of length ``h`` from time ``t`` at constant heading.

    ``k1``, the velocity at ``r``, may be passed when the caller already has it.
    """
    k1 = velocity(field, r, direction, v0, t) if k1 is None else k1
    return r + h * k1


def rk4_step(field: Field, r: Array, direction: Array, v0, h, k1=None, t=0.0) -> Array:
    """One classical fourth-order Runge-Kutta step of length ``h`` from time ``t`` at
    constant heading.

    ``k1``, the velocity at ``r`` and ``t``, may be passed when the caller already has it (a
    chain of substeps reuses the end velocity of one as the start of the next).
    """
    k1 = velocity(field, r, direction, v0, t) if k1 is None else k1
    k2 = velocity(field, r + 0.5 * h * k1, direction, v0, t + 0.5 * h)
    k3 = velocity(field, r + 0.5 * h * k2, direction, v0, t + 0.5 * h)
    k4 = velocity(field, r + h * k3, direction, v0, t + h)
    return r + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def substep_move(field: Field, h, v0) -> float | None:
    """Node spacings a substep of length ``h`` may move through a gridded field.

    The move at the fastest speed the field allows, v0 + max |f|, in units of the node
    spacing; None for analytic fields (and callables), which have no node spacing.
    """
    scale = field.resolution()
    if scale is None:
        return None
    return float(h) * (float(v0) + scale.max_speed) / scale.spacing


def resolving_substeps(field: Field, dt, v0, nodes_per_substep=NODES_PER_SUBSTEP) -> int:
    """The number of substeps of a step ``dt`` that resolves ``field``.

    A gridded field is resolved when one substep moves the particle at most
    ``nodes_per_substep`` node spacings (``substep_move``). Analytic fields (and callables,
    whose scale is unknown) need one substep.

    Args:
        field: the external field.
        dt: the step's duration (concrete, > 0).
        v0: self-propulsion speed (concrete).
        nodes_per_substep: the longest move of one substep, in node spacings.

    Returns:
        An integer >= 1.
    """
    move = substep_move(field, dt, v0)
    if move is None:
        return 1
    return max(1, math.ceil(move / nodes_per_substep - 1e-9))


def integrator(name: str) -> Callable:
    """Returns the step function called ``name`` (one of ``INTEGRATORS``)."""
    if name not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {name!r}")
    return rk4_step if name == "rk4" else euler_step


def _hermite(s, r0, u0, r1, u1, h):
    """Cubic Hermite point and derivative (d/ds) at fraction s of a step of length h."""
    s2, s3 = s * s, s * s * s
    point = (
        (2 * s3 - 3 * s2 + 1) * r0
        + (s3 - 2 * s2 + s) * h * u0
        + (-2 * s3 + 3 * s2) * r1
        + (s3 - s2) * h * u1
    )
    derivative = (
        (6 * s2 - 6 * s) * r0
        + (3 * s2 - 4 * s + 1) * h * u0
        + (-6 * s2 + 6 * s) * r1
        + (3 * s2 - 2 * s) * h * u1
    )
    return point, derivative


def first_entry(
    r0: Array,
    r1: Array,
    center: Array,
    radius,
    velocities: tuple[Array, Array] | None = None,
    h=None,
    newton_iterations: int = 3,
):
    """Where a step from r0 to r1 first enters the ball |r - center| <= radius.

    The entry is found on the straight chord r0 -> r1 (exact for Euler steps); when the end
    velocities are given it is refined by Newton's method on the cubic Hermite curve through
    (r0, u0) and (r1, u1), which follows an RK4 step to fourth order.

    Args:
        r0: position at the start of the step, shape (2,).
        r1: position at its end, shape (2,).
        center: centre of the ball, shape (2,).
        radius: radius of the ball.
        velocities: optional (u0, u1), the velocities dr/dt at r0 and r1.
        h: the step's duration (needed with ``velocities``).
        newton_iterations: refinement iterations on the Hermite curve.

    Returns:
        (hit, fraction, point): whether the ball is entered during the step, the fraction of
        the step (in [0, 1]) at which it is, and the entry point. ``fraction`` is 1 and
        ``point`` is r1 when there is no hit.
    """
    chord = r1 - r0
    offset = r0 - center
    a = jnp.maximum(jnp.dot(chord, chord), 1e-30)
    b = 2.0 * jnp.dot(offset, chord)
    c = jnp.dot(offset, offset) - radius**2
    discriminant = b * b - 4.0 * a * c
    fraction = (-b - jnp.sqrt(jnp.maximum(discriminant, 0.0))) / (2.0 * a)
    fraction = jnp.where(c <= 0.0, 0.0, fraction)
    hit = (discriminant >= 0.0) & (fraction <= 1.0) & ((fraction >= 0.0) | (c <= 0.0))
    fraction = jnp.clip(fraction, 0.0, 1.0)
    if velocities is None:
        point = r0 + fraction * chord
    else:
        u0, u1 = velocities

        def newton(s, _):
            point, derivative = _hermite(s, r0, u0, r1, u1, h)
            gap = point - center
            g = jnp.dot(gap, gap) - radius**2
            slope = 2.0 * jnp.dot(gap, derivative)
            # Entering the ball, |r - c| decreases: slope < 0; keep Newton away from 0.
            slope = jnp.minimum(slope, -1e-12)
            return jnp.clip(s - g / slope, 0.0, 1.0), None

        refined, _ = jax.lax.scan(newton, fraction, None, length=newton_iterations)
        fraction = jnp.where(c <= 0.0, 0.0, refined)
        point, _ = _hermite(fraction, r0, u0, r1, u1, h)
    fraction = jnp.where(hit, fraction, 1.0)
    point = jnp.where(hit, point, r1)
    return hit, fraction, point


class BallMove(NamedTuple):
    """One integrator step and where it first enters a ball (see ``move_into_ball``).

    Attributes:
        end: the position after the full step.
        end_velocity: dr/dt at ``end`` (reusable as the next step's first RK4 stage).
        hit: whether the step enters the ball.
        fraction: the fraction of the step at which it does (1 without a hit).
        entry: the entry point (``end`` without a hit).
    """

    end: Array
    end_velocity: Array
    hit: Array
    fraction: Array
    entry: Array


def move_into_ball(field: Field, r: Array, direction: Array, v0, h, center: Array, radius,
                   start_velocity: Array | None = None, scheme: str = "rk4",
                   t=0.0) -> BallMove:
    """One step of heading ``direction`` from ``r`` and its first entry into a ball.

    The one kernel every flight in apnjax uses (the environment, HJ's feedback flight, the
    planners' and the certified paths' flights), so that arrival inside a step is decided
    the same way everywhere: on the cubic Hermite curve through both ends for RK4 (fourth
    order), on the chord for Euler (exact).

    Args:
        field, r, direction, v0, h: as ``rk4_step``.
        center, radius: the ball.
        start_velocity: dr/dt at ``r`` if already known (saves one field evaluation).
        scheme: the integrator, ``"rk4"`` or ``"euler"``.
        t: the time at ``r`` (read by unsteady fields only).

    Returns:
        A ``BallMove`` (its ``end_velocity`` at time t + h).
    """
    if start_velocity is None:
        start_velocity = velocity(field, r, direction, v0, t)
    end = integrator(scheme)(field, r, direction, v0, h, start_velocity, t)
    end_velocity = velocity(field, end, direction, v0, t + h)
    velocities = (start_velocity, end_velocity) if scheme == "rk4" else None
    hit, fraction, entry = first_entry(r, end, center, radius, velocities, h)
    return BallMove(end, end_velocity, hit, fraction, entry)
