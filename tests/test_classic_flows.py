"""The classic steady flows of flow navigation: closed forms and invariants."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import dynamics, fields
from apnjax import env as envlib
from apnjax.env import EnvParams

CLASSICS = {
    "taylor-green": fields.taylor_green(0.8, cell=1.5),
    "lamb-oseen": fields.lamb_oseen(2.0, 0.4, center=(0.3, -0.2)),
    "cylinder": fields.cylinder(0.7, 0.5, center=(0.1, 0.2)),
}


def _points(n=200, seed=0):
    points = np.random.default_rng(seed).uniform(-2.0, 2.0, size=(n, 2))
    # Away from the cylinder's inside, where its formula is only a continuation.
    keep = np.hypot(points[:, 0] - 0.1, points[:, 1] - 0.2) > 0.6
    return points[keep]


def _jacobians(field, points):
    with jax.enable_x64(True):
        return np.asarray(jax.vmap(jax.jacfwd(field))(jnp.asarray(points, jnp.float64)))


@pytest.mark.parametrize("name", CLASSICS)
def test_the_classic_flows_are_incompressible(name):
    jacobian = _jacobians(CLASSICS[name], _points())
    np.testing.assert_allclose(np.trace(jacobian, axis1=1, axis2=2), 0.0, atol=1e-9)


def test_taylor_green_closed_form_and_stagnation_points():
    flow, points = CLASSICS["taylor-green"], _points()
    x, y = points[:, 0] * np.pi / 1.5, points[:, 1] * np.pi / 1.5
    expected = np.stack([0.8 * np.sin(x) * np.cos(y), -0.8 * np.cos(x) * np.sin(y)], axis=-1)
    np.testing.assert_allclose(flow(points), expected, rtol=1e-5, atol=1e-6)
    corners = np.array([[0.0, 0.0], [1.5, 1.5], [-1.5, 3.0]])
    np.testing.assert_allclose(flow(corners), 0.0, atol=1e-6)


def test_lamb_oseen_is_a_counter_clockwise_swirl_with_its_speed_profile():
    vortex, center = CLASSICS["lamb-oseen"], np.array([0.3, -0.2])
    points = _points()
    offset = points - center
    rho = np.hypot(offset[:, 0], offset[:, 1])
    velocity = np.asarray(vortex(points))
    np.testing.assert_allclose(np.sum(velocity * offset, axis=-1), 0.0, atol=1e-6)  # azimuthal
    cross = offset[:, 0] * velocity[:, 1] - offset[:, 1] * velocity[:, 0]
    assert np.all(cross > 0)  # Gamma > 0: counter-clockwise
    speed = 2.0 / (2 * np.pi * rho) * (1 - np.exp(-(rho / 0.4) ** 2))
    np.testing.assert_allclose(np.linalg.norm(velocity, axis=-1), speed, rtol=1e-5)
    # Finite and still in the core: a rigid rotation at Gamma / (2 pi a^2).
    np.testing.assert_allclose(vortex(center), 0.0, atol=1e-7)
    near = center + np.array([1e-4, 0.0])
    np.testing.assert_allclose(vortex(near)[1], 2.0 / (2 * np.pi * 0.16) * 1e-4, rtol=1e-3)


def test_cylinder_flow_slips_along_the_wall_and_is_uniform_far_away():
    flow, center, radius = CLASSICS["cylinder"], np.array([0.1, 0.2]), 0.5
    angles = np.linspace(0, 2 * np.pi, 37)
    normal = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    on_wall = np.asarray(flow(center + radius * normal))
    np.testing.assert_allclose(np.sum(on_wall * normal, axis=-1), 0.0, atol=1e-6)
    # On the wall the speed is 2 U |sin theta|: 2 U at the poles, zero at the stagnation points.
    np.testing.assert_allclose(np.linalg.norm(on_wall, axis=-1),
                               2 * 0.7 * np.abs(np.sin(angles)), atol=1e-5)
    np.testing.assert_allclose(flow(center + np.array([0.0, 400.0])), [0.7, 0.0], atol=1e-5)
    jacobian = _jacobians(flow, _points())
    np.testing.assert_allclose(jacobian[:, 1, 0], jacobian[:, 0, 1], atol=1e-9)  # irrotational


STRENGTHS = {"taylor-green": "speed", "lamb-oseen": "circulation", "cylinder": "speed"}


@pytest.mark.parametrize("name", CLASSICS)
def test_their_strengths_vmap_as_leaves(name):
    field, strength = CLASSICS[name], STRENGTHS[name]
    r, scales = jnp.asarray([0.9, 0.7]), jnp.asarray([0.5, 1.0, 2.0])
    base = getattr(field, strength)
    batched = jax.vmap(lambda s: dataclasses.replace(field, **{strength: base * s})(r))(scales)
    for row, s in zip(batched, scales, strict=True):
        np.testing.assert_allclose(row, s * np.asarray(field(r)), rtol=1e-5)


def test_the_environment_flies_a_classic_flow_as_the_integrator_does():
    env = EnvParams(field=CLASSICS["taylor-green"], domain=(-1.0, 1.0, -1.0, 1.0),
                    start=(-0.5, -0.5), target=(0.5, 0.5), target_radius=0.1, dt=0.1,
                    resolution=(20, 20), max_steps=100)
    _, state = envlib.reset(jax.random.key(0), env)
    _, moved, *_ = envlib.step(jax.random.key(1), state, jnp.int32(0), env)
    r = jnp.asarray(env.start)
    for _ in range(env.substeps):
        r = dynamics.rk4_step(env.field, r, dynamics.heading(0.0), 1.0, 0.1 / env.substeps)
    np.testing.assert_allclose(moved.position, r, rtol=1e-5)


@pytest.mark.parametrize(("make", "match"), [
    (lambda: fields.taylor_green(1.0, cell=0.0), "cell"),
    (lambda: fields.taylor_green(float("nan")), "speed"),
    (lambda: fields.lamb_oseen(1.0, -0.1), "core_radius"),
    (lambda: fields.lamb_oseen(1.0, 0.1, center=(0.0,)), "center"),
    (lambda: fields.cylinder(1.0, 0.0), "radius"),
    (lambda: fields.cylinder(1.0, 0.5, center=(0.0, float("inf"))), "center"),
])
def test_bad_parameters_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()
