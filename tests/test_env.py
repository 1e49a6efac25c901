import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from apnjax import dynamics, env, fields


def make_params(**overrides):
    values = dict(
        field=fields.linear(0.0),
        domain=(-1.0, 3.0, -1.0, 3.0),
        start=(0.0, 0.0),
        target=(2.03, 0.0),
        target_radius=0.1,
        dt=0.1,
        resolution=(40, 40),
        max_steps=50,
    )
    values.update(overrides)
    return env.EnvParams(**values)


def run_constant(params, action, steps):
    obs, state = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    for _ in range(steps):
        obs, state, reward, terminated, truncated, info = step(
            jax.random.key(0), state, jnp.int32(action), params
        )
        if terminated or truncated:
            break
    return obs, state, reward, terminated, truncated, info


def linear_flow_solution(r0, psi, k, t):
    """Closed form of dr/dt = (cos psi, sin psi) + (k x, 0)."""
    c = np.cos(psi)
    x = (r0[0] + c / k) * np.exp(k * t) - c / k
    y = r0[1] + np.sin(psi) * t
    return np.array([x, y])


@pytest.mark.parametrize("substeps", [1, 4])
def test_rk4_step_matches_linear_flow_closed_form(substeps):
    k, psi, r0 = 0.6, 2 * np.pi * 12 / 60, np.array([0.7, 0.3])
    params = make_params(field=fields.linear(k), start=tuple(r0), target=(2.9, 2.9),
                         substeps=substeps)
    _, state = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    for n in range(1, 11):
        _, state, *_ = step(jax.random.key(0), state, jnp.int32(12), params)
        expected = linear_flow_solution(r0, psi, k, 0.1 * n)
        np.testing.assert_allclose(state.position, expected, rtol=2e-6, atol=2e-6)


def test_euler_is_first_order():
    k, psi, r0 = 0.6, 0.3, np.array([0.5, 0.5])
    field, direction = fields.linear(k), dynamics.heading(jnp.float32(psi))
    errors = []
    for h in (0.02, 0.01):
        r = jnp.asarray(r0, dtype=jnp.float32)
        for _ in range(round(0.2 / h)):
            r = dynamics.euler_step(field, r, direction, 1.0, h)
        errors.append(np.abs(np.asarray(r) - linear_flow_solution(r0, psi, k, 0.2)).max())
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.1)


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
@pytest.mark.parametrize("substeps", [1, 3])
def test_straight_heading_in_zero_flow_arrives_at_analytic_time(integrator, substeps):
    params = make_params(integrator=integrator, substeps=substeps)
    _, state, reward, terminated, truncated, info = run_constant(params, 0, 50)
    expected = 2.03 - 0.1  # distance to the ball's surface at v0 = 1
    assert bool(terminated) and bool(info["arrived"]) and not bool(truncated)
    assert float(info["arrival_time"]) == pytest.approx(expected, abs=1e-5)
    assert float(state.time) == pytest.approx(expected, abs=1e-5)
    assert int(state.step) == 20  # arrival during the 20th step
    np.testing.assert_allclose(state.position, [1.93, 0.0], atol=1e-5)
    assert float(reward) == pytest.approx(-0.1 + 10.0)


def test_crossing_the_ball_inside_one_step_is_detected():
    # dt = 1: the step jumps from (0, 0) to (1, 0); both ends lie outside the ball at 0.5.
    params = make_params(target=(0.5, 0.02), target_radius=0.1, dt=1.0)
    _, _, _, terminated, _, info = run_constant(params, 0, 1)
    assert bool(info["arrived"]) and bool(terminated)
    assert float(info["arrival_time"]) == pytest.approx(0.5 - np.sqrt(0.1**2 - 0.02**2), abs=1e-5)


def test_arrival_time_in_linear_flow_matches_closed_form():
    k, action = 0.6, 10
    psi = 2 * np.pi * action / 60
    r0 = np.array([0.0, 0.0])
    target = linear_flow_solution(r0, psi, k, 1.234) + np.array([0.05, -0.03])
    radius = 0.08
    params = make_params(field=fields.linear(k), target=tuple(target), target_radius=radius,
                         domain=(-1.0, 4.0, -1.0, 4.0), dt=0.25)

    def gap(t):
        return np.linalg.norm(linear_flow_solution(r0, psi, k, t) - target) - radius

    exact = brentq(gap, 0.5, 1.234)
    _, _, _, _, _, info = run_constant(params, action, 20)
    assert bool(info["arrived"])
    assert float(info["arrival_time"]) == pytest.approx(exact, abs=2e-5)


def test_leaving_the_domain_terminates_with_penalty():
    params = make_params(target=(2.0, 2.0), boundary_penalty_multiplier=2.0)
    _, state, reward, terminated, truncated, info = run_constant(params, 30, 50)  # heading -x
    assert bool(terminated) and bool(info["left_domain"]) and not bool(info["arrived"])
    assert not bool(truncated)
    # The episode ends where the path crosses the boundary, not where the step overshot it.
    assert float(state.position[0]) == pytest.approx(-1.0, abs=1e-6)
    assert float(reward) == pytest.approx(-0.1 + 2.0 * 50 * -0.1)
    assert float(info["arrival_time"]) == np.inf


def test_truncation_is_kept_apart_from_termination():
    params = make_params(target=(2.0, 2.0), max_steps=5)
    _, state, reward, terminated, truncated, info = run_constant(params, 15, 5)  # heading +y
    assert bool(truncated) and not bool(terminated)
    assert int(state.step) == 5
    assert float(reward) == pytest.approx(-0.1)


def test_partial_step_charge_measures_continuous_time():
    params = make_params(charge_partial_step=True)
    _, _, reward, _, _, info = run_constant(params, 0, 50)
    used = (float(info["arrival_time"]) - 1.9) / 0.1  # fraction of the 20th step
    assert float(reward) == pytest.approx(-0.1 * used + 10.0, abs=1e-5)


def test_observation_cells():
    params = make_params(resolution=(4, 2), domain=(0.0, 4.0, 0.0, 2.0), start=(0.5, 0.5),
                         target=(3.5, 1.5))
    points = jnp.array([[0.5, 0.5], [0.5, 1.5], [3.9, 0.1], [3.9, 1.9], [-5.0, 9.0]])
    np.testing.assert_array_equal(env.cell_index(points, params), [0, 1, 6, 7, 1])
    centres = env.cell_centers(params)
    np.testing.assert_array_equal(env.cell_index(centres, params), np.arange(8))
    image = env.one_hot_image(jnp.int32(5), params)
    assert image.shape == (4, 2) and float(image.sum()) == 1.0 and float(image[2, 1]) == 1.0


def random_states(params, n, seed=0):
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-0.5, 2.5, size=(n, 2)).astype(np.float32)
    state = env.EnvState(
        position=jnp.asarray(positions),
        step=jnp.asarray(rng.integers(0, 40, n), dtype=jnp.int32),
        time=jnp.asarray(rng.uniform(0, 4, n), dtype=jnp.float32),
    )
    actions = jnp.asarray(rng.integers(0, 60, n), dtype=jnp.int32)
    return state, actions


def test_vmap_over_1000_agents_equals_a_loop():
    params = make_params(field=fields.shear(-0.8), substeps=2, target=(1.0, 0.5),
                         target_radius=0.3)
    states, actions = random_states(params, 1000)
    keys = jax.random.split(jax.random.key(1), 1000)
    batched = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(keys, states, actions, params)
    single = jax.jit(env.step)
    for i in range(1000):
        state = jax.tree.map(lambda leaf, i=i: leaf[i], states)
        looped = single(keys[i], state, actions[i], params)
        # Vectorised and scalar code may round the last bit differently (fused ops).
        for a, b in zip(jax.tree.leaves(looped), jax.tree.leaves(batched), strict=True):
            np.testing.assert_allclose(a, b[i], rtol=1e-6, atol=1e-6)
    assert 0 < int(batched[5]["arrived"].sum()) < 1000  # some agents arrive, most do not


def test_jit_equals_no_jit():
    params = make_params(field=fields.shear(-0.8))
    states, actions = random_states(params, 8, seed=2)
    state = jax.tree.map(lambda leaf: leaf[0], states)
    eager = env.step(jax.random.key(0), state, actions[0], params)
    jitted = jax.jit(env.step)(jax.random.key(0), state, actions[0], params)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def test_changing_leaf_values_does_not_recompile():
    step = jax.jit(env.step)
    params = make_params(field=fields.linear(0.3))
    _, state = env.reset(jax.random.key(0), params)
    step(jax.random.key(0), state, jnp.int32(3), params)
    size = step._cache_size()
    for k, dt in [(0.6, 0.05), (1.0, 0.2)]:
        other = dataclasses.replace(params, field=fields.linear(k), dt=dt, target_radius=0.2)
        step(jax.random.key(0), state, jnp.int32(3), other)
    assert step._cache_size() == size


def test_params_vmap_over_field_strength():
    params = make_params(field=fields.linear(0.0), target=(2.5, 2.5))
    _, state = env.reset(jax.random.key(0), params)

    def end_x(k):
        swept = dataclasses.replace(params, field=fields.LinearFlow(k))
        return env.step(jax.random.key(0), state, jnp.int32(0), swept)[1].position[0]

    out = jax.vmap(end_x)(jnp.array([0.0, 1.0]))
    np.testing.assert_allclose(out, [0.1, np.expm1(0.1)], rtol=1e-5)


def test_rollout_masks_after_the_end():
    params = make_params()
    policy = lambda key, obs: jnp.int32(0)  # noqa: E731
    trajectory = jax.jit(env.rollout, static_argnums=2)(jax.random.key(0), params, policy)
    assert bool(trajectory.arrived) and not bool(trajectory.left_domain)
    assert int(trajectory.length) == 20 == int(trajectory.live.sum())
    assert float(trajectory.time) == pytest.approx(1.93, abs=1e-5)
    assert float(trajectory.total_reward) == pytest.approx(20 * -0.1 + 10.0, abs=1e-5)
    np.testing.assert_array_equal(trajectory.positions[21:], trajectory.positions[20:-1])
    np.testing.assert_array_equal(trajectory.rewards[20:], 0.0)
    np.testing.assert_allclose(trajectory.positions[0], params.start)
    eager = env.rollout(jax.random.key(0), params, policy)
    np.testing.assert_allclose(eager.positions, trajectory.positions, atol=1e-6)


def test_a_timeout_penalty_is_charged_exactly_once_at_truncation():
    params = make_params(max_steps=6, timeout_penalty_multiplier=1.5, target=(2.0, 2.0))
    trajectory = env.rollout(jax.random.key(0), params, lambda key, obs: jnp.int32(15))  # +y
    assert not bool(trajectory.arrived) and not bool(trajectory.left_domain)
    rewards = np.asarray(trajectory.rewards)
    np.testing.assert_allclose(rewards[:-1], -0.1)
    assert rewards[-1] == pytest.approx(-0.1 + 1.5 * 6 * -0.1)
    # No penalty by default, and none on termination.
    default = env.rollout(jax.random.key(0), make_params(max_steps=6, target=(2.0, 2.0)),
                          lambda key, obs: jnp.int32(15))
    np.testing.assert_allclose(np.asarray(default.rewards), -0.1)
    leaving = make_params(max_steps=50, timeout_penalty_multiplier=1.5, target=(2.0, 2.0))
    _, _, reward, terminated, truncated, _ = run_constant(leaving, 30, 50)
    assert bool(terminated) and not bool(truncated)
    assert float(reward) == pytest.approx(-0.1 + 50 * -0.1)
