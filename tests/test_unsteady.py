"""Unsteady fields f(r, t): the double gyre, snapshot series, the time in every flight, and
optima that follow the field in time."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import brentq

from apnjax import dynamics, env, fields, presets
from apnjax.optimal import certified, hj, shooting

DOMAIN = (0.0, 2.0, -1.0, 1.0)
START, TARGET, RADIUS = (0.2, 0.0), (1.8, 0.0), 0.05


def _double_gyre_numpy(x, y, t, A=0.1, eps=0.25, omega=2 * np.pi / 10):
    a = eps * np.sin(omega * t)
    g = a * x**2 + (1 - 2 * a) * x
    return (-np.pi * A * np.sin(np.pi * g) * np.cos(np.pi * y),
            np.pi * A * np.cos(np.pi * g) * np.sin(np.pi * y) * (2 * a * x + 1 - 2 * a))


def test_double_gyre_matches_its_stream_function_and_is_divergence_free():
    gyre = fields.double_gyre()
    rng = np.random.default_rng(0)
    points = rng.uniform([0, 0], [2, 1], (50, 2))
    for t in (0.0, 1.7, 4.2):
        u, v = _double_gyre_numpy(points[:, 0], points[:, 1], t)
        np.testing.assert_allclose(np.asarray(gyre(jnp.asarray(points, jnp.float32), t)),
                                   np.stack([u, v], -1), atol=2e-6)
        divergence = jax.vmap(lambda r, t=t: jnp.trace(jax.jacfwd(lambda q: gyre(q, t))(r)))
        np.testing.assert_allclose(divergence(jnp.asarray(points, jnp.float32)), 0.0,
                                   atol=2e-5)
    # Its walls are streamlines: no flow through y = 0, 1 and x = 0, 2 at any time.
    wall = jnp.array([[0.7, 0.0], [1.3, 1.0]])
    assert np.allclose(np.asarray(gyre(wall, 3.0))[:, 1], 0.0, atol=1e-7)
    side = jnp.array([[0.0, 0.3], [2.0, 0.6]])
    assert np.allclose(np.asarray(gyre(side, 3.0))[:, 0], 0.0, atol=1e-6)
    assert not gyre.steady and fields.linear(1.0).steady


def _series():
    """Snapshots of f = (x t, -y + t^2) on a grid: bilinear in space, not linear in time."""
    x, y = np.linspace(0.0, 2.0, 11), np.linspace(-1.0, 1.0, 9)
    t = np.array([0.0, 0.5, 1.5, 3.0])  # uneven spacing
    gx, gy = np.meshgrid(x, y, indexing="ij")
    fx = np.stack([gx * s for s in t])
    fy = np.stack([-gy + s**2 for s in t])
    return fields.from_grid(fx, fy, x, y, t=t), (t, x, y, fx, fy)


def test_a_snapshot_series_interpolates_linearly_in_time_and_bilinearly_in_space():
    series, (t, x, y, fx, fy) = _series()
    assert isinstance(series, fields.GridSeries) and not series.steady
    assert series.time_range() == (0.0, 3.0)
    reference = [RegularGridInterpolator((t, x, y), data) for data in (fx, fy)]
    rng = np.random.default_rng(1)
    points = rng.uniform([0, -1], [2, 1], (40, 2))
    for time in (0.0, 0.2, 0.5, 1.0, 2.9, 3.0):
        expected = np.stack([r(np.column_stack([np.full(40, time), points]))
                             for r in reference], -1)
        got = series(jnp.asarray(points, jnp.float32), time)
        np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-5, atol=1e-5)
    # Traced times (inside jit) give the same values.
    jitted = jax.jit(lambda r, s: series(r, s))
    np.testing.assert_allclose(np.asarray(jitted(jnp.asarray(points, jnp.float32), 2.2)),
                               np.asarray(series(jnp.asarray(points, jnp.float32), 2.2)),
                               rtol=1e-6)


def test_bad_snapshot_series_and_times_outside_them_are_clear_errors():
    series, (t, x, y, fx, fy) = _series()
    with pytest.raises(ValueError, match=r"t = 3.5 lies outside the series' times \[0, 3\]"):
        series(jnp.zeros(2), 3.5)
    with pytest.raises(ValueError, match=r"strictly increasing; t\[2\] = 0.5 follows"):
        fields.from_grid(fx, fy, x, y, t=[0.0, 0.5, 0.5, 3.0])
    with pytest.raises(ValueError, match=r"fx must have shape \(len\(t\), len\(x\), len\(y\)\)"):
        fields.from_grid(fx[:3], fy, x, y, t=t)
    # An episode longer than the data, or a front run past it.
    with pytest.raises(ValueError, match=r"known for t in \[0, 3\] but an episode runs over "
                                         r"\[0, max_steps \* dt\] = \[0, 10\]"):
        env.EnvParams(field=series, domain=DOMAIN, start=START, target=TARGET,
                      target_radius=RADIUS, dt=0.1, max_steps=100, substeps=1)
    with pytest.raises(ValueError, match=r"front runs over \[0, max_time\] = \[0, 5\]"):
        hj(series, DOMAIN, START, TARGET, radius=RADIUS, grid=21, max_time=5.0)
    gyre = fields.double_gyre()
    with pytest.raises(ValueError, match="front='target' needs a steady field"):
        hj(gyre, (0, 2, 0, 1), (0.1, 0.5), (1.9, 0.5), radius=RADIUS, front="target")
    with pytest.raises(ValueError, match="epsilon must be"):
        fields.double_gyre(epsilon=-0.1)


def test_a_steady_field_never_reads_the_time():
    # The time is dead code for steady fields: no equation of their velocity uses it.
    for field in (fields.linear(0.5), fields.taylor_green(0.8), fields.grf(4.0, 1.0, 0, n=16)):
        jaxpr = jax.make_jaxpr(dynamics.velocity, static_argnums=())(
            field, jnp.zeros(2), jnp.array([1.0, 0.0]), 1.0, jnp.float32(0.3))
        time = jaxpr.jaxpr.invars[-1]
        assert all(time not in eqn.invars for eqn in jaxpr.jaxpr.eqns)
        assert time not in jaxpr.jaxpr.outvars
    # And an environment step is the same at any clock reading.
    params = presets.preset("taylor-green").env
    _, state = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    first = step(jax.random.key(1), state, jnp.int32(7), params)
    later = step(jax.random.key(1), state._replace(time=jnp.float32(5.0)), jnp.int32(7), params)
    np.testing.assert_array_equal(np.asarray(first[1].position), np.asarray(later[1].position))


def test_environment_steps_follow_the_field_in_time():
    # f = (cos t, 0): flying heading +y for time T moves the particle to (sin T, T).
    drift = fields.from_callable(lambda r, t: jnp.stack([jnp.cos(t), 0.0 * t]),
                                 time_dependent=True)
    params = env.EnvParams(field=drift, domain=(-3.0, 3.0, -1.0, 9.0), start=(0.0, 0.0),
                           target=(-2.5, 8.5), target_radius=0.1, dt=0.25, max_steps=40,
                           resolution=(12, 20), n_headings=4)
    assert params.substeps == 1
    _, state = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    for _ in range(20):
        _, state, *_ = step(jax.random.key(0), state, jnp.int32(1), params)
    time = float(state.time)
    np.testing.assert_allclose(time, 5.0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(state.position), [math.sin(time), time], atol=2e-5)


def _uniform_reach_time(drift, a=0.0):
    """The exact minimum time into the ball with a spatially uniform drift f(t) =
    drift + (a t, 0): the reachable set at T is the ball of radius v0 T around
    start + integral of f."""
    offset = np.subtract(TARGET, START)

    def gap(time):
        carried = np.asarray(drift) * time + np.array([0.5 * a * time**2, 0.0])
        return np.linalg.norm(offset - carried) - time - RADIUS

    return brentq(gap, 1e-6, 10.0)


def test_hj_from_the_start_gives_the_exact_time_in_a_time_dependent_drift():
    # f(t) = (-0.1 t, 0.1): a head wind that grows; the optimum has a closed form.
    a = -0.1
    gusting = fields.from_callable(lambda r, t: jnp.stack([a * t, 0.1 + 0.0 * t]),
                                   time_dependent=True)
    exact = _uniform_reach_time((0.0, 0.1), a=a)
    solution = hj(gusting, DOMAIN, START, TARGET, radius=RADIUS, grid=81)
    assert solution.front == "start" and solution.reachable
    assert abs(solution.flown_time / exact - 1) < 5e-3
    assert solution.flown_time >= exact * (1 - 1e-4)  # a flown path cannot beat the optimum
    # Shooting from HJ's flight finds the closed form more closely still.
    steps = len(solution.headings)
    durations = np.diff(np.linspace(0.0, solution.flown_time, steps + 1))
    shot = shooting.shoot(gusting, START, TARGET, RADIUS, solution.headings, durations,
                          v0=1.0, lower=(0.0, -1.0), upper=(2.0, 1.0))
    assert abs(shot.time / exact - 1) < 1e-3


def test_a_uniform_flow_written_as_unsteady_gives_the_steady_answer():
    steady = fields.from_callable(lambda r: jnp.array([0.3, 0.1]))
    unsteady = fields.from_callable(lambda r, t: jnp.array([0.3, 0.1]), time_dependent=True)
    exact = _uniform_reach_time((0.3, 0.1))
    backward = hj(steady, DOMAIN, START, TARGET, radius=RADIUS, grid=81)
    forward = hj(unsteady, DOMAIN, START, TARGET, radius=RADIUS, grid=81)
    assert (backward.front, forward.front) == ("target", "start")
    for solution in (backward, forward):
        assert abs(solution.flown_time / exact - 1) < 5e-3
    assert abs(forward.flown_time / backward.flown_time - 1) < 5e-3


@pytest.mark.slow
def test_the_double_gyre_crossing_is_certified_by_hj_and_shooting():
    params = presets.preset("double-gyre").env
    solution = certified(params.field, params.domain, params.start, params.target,
                         radius=float(params.target_radius), hj_grid=(201, 101))
    assert solution.reachable and solution.converged
    assert set(solution.methods) == {"hj low", "hj very_high", "shooting"}
    assert any("graph: skipped" in note for note in solution.notes)
    # The gyres carry it: faster than the straight crossing of still water.
    straight = np.linalg.norm(np.subtract(params.target, params.start)) - params.target_radius
    assert solution.time < 0.97 * straight
