"""Noisy swimmers: translational and rotational diffusion in the environment step."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import env, fields, preset
from apnjax.env import EnvParams

STILL = EnvParams(field=fields.linear(0.0), domain=(-50.0, 50.0, -50.0, 50.0), start=(0.0, 0.0),
                  target=(40.0, 40.0), target_radius=0.5, dt=0.5, resolution=(10, 10),
                  max_steps=100, substeps=10)


def _steps(params, n_agents, n_steps, action=0, seed=0):
    """Positions (n_agents, 2) and end orientations after ``n_steps`` steps of one heading."""
    def one(key):
        _, state = env.reset(key, params)

        def body(carry, key):
            state, _ = carry
            _, state, _, _, _, info = env.step(key, state, jnp.int32(action), params)
            return (state, info["orientation"]), None

        (state, orientation), _ = jax.lax.scan(body, (state, jnp.float32(0.0)),
                                               jax.random.split(key, n_steps))
        return state.position, orientation

    return jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(seed), n_agents))


@pytest.mark.parametrize("name", ["linear-I", "grf4-I"])
def test_zero_diffusion_flies_exactly_the_deterministic_step(name):
    params = preset(name).env
    noisy = dataclasses.replace(params, translational_diffusion=0.0, rotational_diffusion=0.0)
    assert noisy.stochastic and not params.stochastic
    actions = jax.random.randint(jax.random.key(3), (params.max_steps,), 0, 60)
    for key in (jax.random.key(0), jax.random.key(1)):
        plain = env.replay(params, actions, key=key)
        zero = env.replay(noisy, actions, key=key)
        np.testing.assert_array_equal(zero.positions, plain.positions)
        assert float(zero.time) == float(plain.time)


def test_pure_translational_diffusion_has_the_mean_squared_displacement_4_d_t():
    d_t, n_steps, n_agents = 0.05, 8, 4000
    params = dataclasses.replace(STILL, translational_diffusion=d_t)
    positions, _ = _steps(params, n_agents, n_steps)
    elapsed = n_steps * STILL.dt
    drift = np.array([STILL.v0 * elapsed, 0.0])  # heading 0 in zero flow
    squared = np.sum((np.asarray(positions) - drift) ** 2, axis=1)
    # |X|^2 / (2 D t) is chi-squared with 2 degrees of freedom: relative spread 1 / sqrt(N).
    assert squared.mean() == pytest.approx(4 * d_t * elapsed, rel=4 / np.sqrt(n_agents))
    assert abs(np.mean(np.asarray(positions)[:, 1])) < 4 * np.sqrt(2 * d_t * elapsed / n_agents)


def test_rotational_diffusion_decorrelates_the_heading_as_exp_minus_d_r_t():
    d_r, n_agents = 0.8, 4000
    params = dataclasses.replace(STILL, rotational_diffusion=d_r, dt=1.0, substeps=40)
    _, orientation = _steps(params, n_agents, 1, action=15)  # psi = pi / 2
    cosine = np.cos(np.asarray(orientation) - np.pi / 2)
    # theta(dt) - psi ~ N(0, 2 D_r dt): E cos = exp(-D_r dt), Var cos <= 1/2.
    assert cosine.mean() == pytest.approx(np.exp(-d_r * 1.0), abs=4 * np.sqrt(0.5 / n_agents))
    # The orientation starts afresh at every decision: each step decorrelates the same way.
    _, again = _steps(params, n_agents, 3, action=15, seed=1)
    assert np.cos(np.asarray(again) - np.pi / 2).mean() == pytest.approx(
        np.exp(-d_r), abs=4 * np.sqrt(0.5 / n_agents))


def test_vmap_over_a_thousand_noisy_agents_equals_a_loop():
    params = dataclasses.replace(preset("shear-II").env, translational_diffusion=0.01,
                                 rotational_diffusion=0.5)
    n = 1000
    keys = jax.random.split(jax.random.key(7), n)
    actions = jax.random.randint(jax.random.key(8), (n,), 0, 60)
    _, state = env.reset(keys[0], params)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), state)
    step = jax.jit(env.step)
    batched = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(keys, states, actions,
                                                                   params)
    for i in range(0, n, 37):
        one = step(keys[i], state, actions[i], params)
        np.testing.assert_allclose(batched[1].position[i], one[1].position, rtol=1e-6,
                                   atol=1e-7)
    # Different keys, different paths.
    assert np.unique(np.asarray(batched[1].position[:, 0])).size > n // 2


def test_a_negative_or_nan_diffusion_is_refused_by_name():
    with pytest.raises(ValueError, match="translational_diffusion"):
        dataclasses.replace(STILL, translational_diffusion=-0.1)
    with pytest.raises(ValueError, match="rotational_diffusion"):
        dataclasses.replace(STILL, rotational_diffusion=float("nan"))


@pytest.mark.parametrize("mode", ["fast", pytest.param("paper", marks=pytest.mark.slow)])
def test_training_with_zero_diffusion_equals_deterministic_training(mode):
    from test_train import _fast, _host, _leaves_equal, _paper

    from apnjax import training

    cfg = _fast() if mode == "fast" else _paper()
    zero = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, translational_diffusion=0.0,
                                                            rotational_diffusion=0.0))
    plain = training.train(cfg, seeds=2, progress=False)
    noisy = training.train(zero, seeds=2, progress=False)
    _leaves_equal(_host((plain.state.actor.params, plain.curves)),
                  _host((noisy.state.actor.params, noisy.curves)))


def test_noisy_training_gives_every_environment_its_own_noise():
    from test_train import _fast

    from apnjax.agents import cell_batch, rollouts

    cfg = _fast()
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, translational_diffusion=0.02))
    nets = cell_batch.networks_for(cfg)
    # A policy that always takes heading 0: the environments differ only by their noise.
    params = jax.tree.map(jnp.zeros_like, nets.actor.init(jax.random.key(0), jnp.int32(0)))
    bias = params["params"]["logits"]["bias"]
    params["params"]["logits"]["bias"] = bias.at[0].set(100.0)
    pool = rollouts.new_pool(jax.random.key(1), cfg)
    pool, _ = jax.jit(lambda k, p: rollouts.collect_steps(k, p, nets.actor, params, cfg))(
        jax.random.key(2), pool)
    assert np.unique(np.asarray(pool.state.position[:, 0])).size == cfg.algorithm.n_envs
    deterministic = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env,
                                                                     translational_diffusion=None))
    pool, _ = jax.jit(lambda k, p: rollouts.collect_steps(k, p, nets.actor, params,
                                                         deterministic))(
        jax.random.key(2), rollouts.new_pool(jax.random.key(1), deterministic))
    assert np.unique(np.asarray(pool.state.position[:, 0])).size < cfg.algorithm.n_envs


def test_automatic_substeps_resolve_the_noise():
    base = dict(field=fields.linear(0.6), domain=(-0.15, 5.15, -0.15, 5.15), start=(0.0, 0.0),
                target=(5.0, 5.0), target_radius=0.1, dt=0.1)
    assert EnvParams(**base).substeps == 1
    assert EnvParams(**base, rotational_diffusion=0.1).substeps == env.NOISY_SUBSTEPS
    assert EnvParams(**base, rotational_diffusion=0.1, substeps=2).substeps == 2


def test_evaluate_in_a_noisy_environment_reports_the_monte_carlo_arrival():
    from test_train import _fast

    import apnjax
    from apnjax import training

    result = training.train(_fast(n_updates=20, curve_every=10), seeds=2, progress=False)
    plain = apnjax.evaluate(result)
    np.testing.assert_array_equal(plain.arrival_time_error, 0.0)
    # Zero noise: every one of the episodes is the greedy path itself.
    zero_cfg = dataclasses.replace(result.config, env=dataclasses.replace(
        result.config.env, translational_diffusion=0.0))
    # As many episodes as the noisy evaluation below: one compiled program flies both.
    zero = apnjax.evaluate(result.params, config=zero_cfg, episodes=200)
    arrived = np.isfinite(np.asarray(zero.arrival_time))
    np.testing.assert_array_equal(zero.arrival_fraction, arrived.astype(float))
    np.testing.assert_allclose(zero.mean_arrival_time[arrived],
                               np.asarray(zero.arrival_time)[arrived], rtol=1e-6)
    np.testing.assert_allclose(zero.arrival_time_error[arrived], 0.0, atol=1e-6)
    noisy_cfg = dataclasses.replace(result.config, env=dataclasses.replace(
        result.config.env, translational_diffusion=0.01))
    noisy = apnjax.evaluate(result.params, config=noisy_cfg, episodes=200)
    assert np.all((noisy.arrival_fraction >= 0) & (noisy.arrival_fraction <= 1))
    some = noisy.arrival_fraction > 0.05
    assert some.any() and arrived.any()  # the tiny box is learned in 20 updates
    assert np.all(noisy.arrival_time_error[some] > 0)
    with pytest.raises(ValueError, match="episodes"):
        apnjax.evaluate(result.params, config=noisy_cfg, episodes=1)
