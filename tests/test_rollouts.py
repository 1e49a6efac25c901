"""The rollout draws a whole window's random numbers before its scan: it must take the same
steps as drawing them step by step (the reference below, the rollout as first written)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train import SMALL, TINY

from apnjax import config, env
from apnjax.agents import cell_batch, policy_head, rollouts


def _step_by_step(key, pool, actor, params, cfg):
    """Each step draws its action, its env key and the next starts from its own key."""
    env_params, n_envs = cfg.env, cfg.algorithm.n_envs
    step = jax.vmap(env.step, in_axes=(rollouts._env_key_axis(env_params), 0, 0, None))
    actions, rewards, dones = [], [], []
    for step_key in jax.random.split(key, cfg.algorithm.n_steps):
        dist = policy_head.distribution(actor.apply(params, pool.obs), env_params)
        action, _ = policy_head.sample(step_key, dist, env_params)
        obs, state, reward, terminated, truncated, _ = step(
            rollouts._env_keys(step_key, n_envs, env_params), pool.state, action, env_params)
        done = terminated | truncated
        starts = rollouts._episode_starts(jax.random.fold_in(step_key, 1), cfg, n_envs)
        obs, state = env.auto_reset(done, starts, (obs, state))
        pool = rollouts.EnvPool(state, obs, pool.episode_return)
        actions.append(action)
        rewards.append(reward)
        dones.append(done)
    return pool, jnp.stack(actions), jnp.stack(rewards), jnp.stack(dones)


@pytest.mark.parametrize("case", ["discrete, exploring starts", "continuous, noisy"])
def test_window_draws_equal_drawing_step_by_step(case):
    # Episodes of at most 2 steps: they end and restart within the 6-step window.
    small = dataclasses.replace(SMALL, max_steps=2)
    changes = dict(n_envs=6, n_steps=6)
    if case == "discrete, exploring starts":
        changes["exploring_starts"] = 0.5
    else:
        small = dataclasses.replace(small, n_headings=None, translational_diffusion=0.02,
                                    rotational_diffusion=0.5)
        changes["row_updates"] = "dense"
    cfg = config.fast(small, **{**TINY, "n_updates": 4, "curve_every": 2, **changes})
    nets = cell_batch.networks_for(cfg)
    params = nets.actor.init(jax.random.key(0), env.observation_example(cfg.env))
    pool = rollouts.new_pool(jax.random.key(1), cfg)
    key = jax.random.key(2)
    final, trans = rollouts.collect_steps(key, pool, nets.actor, params, cfg)
    ref_pool, actions, rewards, dones = _step_by_step(key, pool, nets.actor, params, cfg)
    np.testing.assert_allclose(np.asarray(trans.actions), actions, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(trans.rewards), rewards, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(trans.dones), np.asarray(dones))
    assert np.asarray(dones).any()  # episodes restart within the window: starts are used
    np.testing.assert_allclose(np.asarray(final.state.position),
                               np.asarray(ref_pool.state.position), rtol=1e-5, atol=1e-6)
