"""apnjax.gymnax: a real gymnax Environment that gymnax's wrappers run unchanged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")
from gymnax.environments import environment  # noqa: E402
from gymnax.wrappers import FlattenObservationWrapper, LogWrapper  # noqa: E402

from apnjax import env as core  # noqa: E402
from apnjax import preset  # noqa: E402
from apnjax.gymnax import GymnaxNavigation  # noqa: E402


def _random_rollout(env, params, n_envs=16, n_steps=40):
    def one_env(key):
        key, reset_key = jax.random.split(key)
        obs, state = env.reset(reset_key, params)

        def one_step(carry, key):
            obs, state = carry
            action_key, step_key = jax.random.split(key)
            action = jax.random.randint(action_key, (), 0, 60)
            obs, state, reward, terminated, truncated, info = env.step(step_key, state, action,
                                                                       params)
            return (obs, state), (obs, reward, terminated | truncated, action)

        return jax.lax.scan(one_step, (obs, state), jax.random.split(key, n_steps))[1]

    return jax.jit(jax.vmap(one_env))(jax.random.split(jax.random.key(0), n_envs))


def test_it_is_a_gymnax_environment_with_explicit_spaces():
    env = GymnaxNavigation.from_preset("linear-I")
    assert isinstance(env, environment.Environment)
    params = env.default_params
    assert env.action_space(params).n == 60 and env.num_actions == 60
    assert env.observation_space(params).n == 53 * 53
    image = GymnaxNavigation.from_preset("linear-I", observation="image")
    assert image.observation_space(params).shape == (53, 53)
    obs, _ = image.reset(jax.random.key(0), params)
    assert obs.shape == (53, 53) and float(obs.sum()) == 1.0


def test_steps_equal_the_pure_environment_until_the_first_reset():
    params = preset("linear-I").env
    env = GymnaxNavigation(params)
    obs, rewards, dones, actions = _random_rollout(env, params, n_envs=4, n_steps=30)
    step = jax.jit(core.step)
    for agent in range(4):
        _, state = core.reset(jax.random.key(0), params)
        for t in range(30):
            cell, state, reward, terminated, truncated, _ = step(
                jax.random.key(0), state, actions[agent, t], params)
            if bool(dones[agent, t]):
                break  # gymnax has reset: the next observation belongs to a new episode
            assert int(obs[agent, t]) == int(cell)
            np.testing.assert_allclose(float(rewards[agent, t]), float(reward), rtol=1e-6)


def test_gymnax_wrappers_and_a_vmapped_rollout_run_unchanged():
    params = preset("shear-II").env
    env = LogWrapper(FlattenObservationWrapper(GymnaxNavigation(params, observation="image")))
    obs, rewards, dones, _ = _random_rollout(env, params, n_envs=8, n_steps=500)
    nx, ny = params.resolution
    assert obs.shape == (8, 500, nx * ny)
    np.testing.assert_allclose(np.asarray(obs).sum(axis=-1), 1.0)
    assert bool(jnp.all(jnp.isfinite(rewards)))
    # 500 random steps exceed the 400-step limit: every agent's episode ended at least once.
    assert bool(jnp.all(dones.any(axis=1)))


def test_the_time_limit_counts_steps_not_physical_time():
    params = preset("linear-I").env
    env = GymnaxNavigation(params)
    _, state = core.reset(jax.random.key(0), params)
    assert not bool(env.is_truncated(state._replace(step=jnp.int32(params.max_steps - 1)),
                                     params))
    assert bool(env.is_truncated(state._replace(step=jnp.int32(params.max_steps)), params))


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="observation"):
        GymnaxNavigation(preset("linear-I").env, observation="pixels")
    with pytest.raises(TypeError, match="EnvParams"):
        GymnaxNavigation({"dt": 0.1})
