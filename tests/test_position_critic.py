"""A critic of the position beside the cell policy (critic_input="position")."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator
from test_train import SMALL, TINY

from apnjax import config, refine, training
from apnjax.agents import cell_batch, networks, optimiser, rollouts
from apnjax.agents.position_critic import PositionBatch, ValueSamples, value_gradient
from apnjax.refinement import prolong_nodes


def _position_cfg(**changes):
    return config.fast(SMALL, **{**TINY, "n_envs": 16, "n_steps": 8, "n_updates": 4,
                                 "curve_every": 2, "critic_input": "position", **changes})


def test_bilinear_matches_scipy_inside_and_clamps_outside():
    rng = np.random.default_rng(0)
    nodes = rng.normal(size=(5, 7)).astype(np.float32)
    points = rng.uniform(-0.2, 1.2, size=(200, 2)).astype(np.float32)
    reference = RegularGridInterpolator((np.linspace(0, 1, 5), np.linspace(0, 1, 7)), nodes)
    expected = reference(np.clip(points, 0.0, 1.0))
    np.testing.assert_allclose(networks.bilinear(jnp.asarray(nodes), jnp.asarray(points)),
                               expected, rtol=1e-5, atol=1e-5)
    # Rows of features interpolate feature by feature.
    rows = rng.normal(size=(5, 7, 3)).astype(np.float32)
    np.testing.assert_allclose(
        networks.bilinear(jnp.asarray(rows), jnp.asarray(points)),
        np.stack([RegularGridInterpolator((np.linspace(0, 1, 5), np.linspace(0, 1, 7)),
                                          rows[..., k])(np.clip(points, 0, 1))
                  for k in range(3)], -1), rtol=1e-5, atol=1e-5)
    # At the nodes, the node values themselves (the last row and column included).
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 7), indexing="ij"), -1)
    np.testing.assert_allclose(networks.bilinear(jnp.asarray(nodes), jnp.asarray(grid)), nodes,
                               rtol=1e-6, atol=1e-6)


def test_value_gradient_descends_the_weighted_value_loss():
    rng = np.random.default_rng(1)
    critic = networks.PositionCritic((3, 4), 8)
    params = critic.init(jax.random.key(0), jnp.zeros(2))
    samples = ValueSamples(jnp.asarray(rng.uniform(size=(30, 2)), jnp.float32),
                           jnp.asarray(rng.normal(size=30), jnp.float32),
                           jnp.asarray(rng.uniform(size=30), jnp.float32))

    def loss(params):
        values = np.asarray(critic.apply(params, samples.positions), np.float64)
        return float(np.sum(np.asarray(samples.weight) * (values - samples.targets) ** 2))

    grad = value_gradient(critic, params, samples)
    # A central difference along the gradient agrees with its squared norm.
    norm2 = sum(float(jnp.sum(g * g)) for g in jax.tree.leaves(grad))
    eps = 1e-3 / np.sqrt(norm2)
    step = lambda sign: jax.tree.map(lambda p, g: p + sign * eps * g, params, grad)  # noqa: E731
    directional = (loss(step(1)) - loss(step(-1))) / (2 * eps)
    assert directional == pytest.approx(norm2, rel=2e-2)


def test_prolonged_nodes_are_the_same_critic_on_the_finer_lattice():
    critic, fine_critic = networks.PositionCritic((3, 5), 6), networks.PositionCritic((6, 10), 6)
    coarse = jax.vmap(critic.init, in_axes=(0, None))(jax.random.split(jax.random.key(2), 2),
                                                      jnp.zeros(2))
    fine = prolong_nodes(coarse, (3, 5), (6, 10))
    assert fine["params"]["nodes"].shape == (2, 7 * 11, 6)
    points = jax.random.uniform(jax.random.key(3), (50, 2))
    for seed in range(2):
        def pick(tree, seed=seed):
            return jax.tree.map(lambda x: x[seed], tree)
        np.testing.assert_allclose(fine_critic.apply(pick(fine), points),
                                   critic.apply(pick(coarse), points), rtol=1e-5, atol=1e-5)


def test_gae_batch_bootstraps_from_the_positions_and_trains_no_cell_critic():
    cfg = _position_cfg(gae_lambda=0.8, normalize_advantages=False)
    nets = cell_batch.networks_for(cfg)
    assert isinstance(nets.critic, networks.PositionCritic)
    actor = optimiser.init_network(nets.actor, jax.random.key(0), cfg)
    critic_params = nets.critic.init(jax.random.key(1), jnp.zeros(2))
    pool = rollouts.new_pool(jax.random.key(2), cfg)
    pool, trans = rollouts.collect_steps(jax.random.key(3), pool, nets.actor, actor.params, cfg)
    batch = rollouts.gae_batch(trans, pool.obs, nets.critic, critic_params, cfg,
                               last_positions=pool.state.position)
    assert isinstance(batch, PositionBatch)
    np.testing.assert_array_equal(batch.actor.value_weight, 0.0)
    # NumPy GAE on the critic's values at the steps' start positions and the last ones.
    domain = np.asarray(SMALL.domain)
    scale = np.array([domain[1] - domain[0], domain[3] - domain[2]])
    where = np.concatenate([np.asarray(trans.positions), np.asarray(pool.state.position)[None]])
    unit = (where - domain[[0, 2]]) / scale
    values = np.asarray(nets.critic.apply(critic_params, jnp.asarray(unit, jnp.float32)))
    rewards, dones = np.asarray(trans.rewards), np.asarray(trans.dones, float)
    gamma, lam = float(cfg.algorithm.discount), float(cfg.algorithm.gae_lambda)
    advantages = np.zeros_like(rewards)
    following = np.zeros(rewards.shape[1])
    for t in reversed(range(rewards.shape[0])):
        delta = rewards[t] + gamma * values[t + 1] * (1 - dones[t]) - values[t]
        following = delta + gamma * lam * (1 - dones[t]) * following
        advantages[t] = following
    targets = (advantages + values[:-1]).reshape(-1)
    np.testing.assert_allclose(batch.critic.positions, unit[:-1].reshape(-1, 2), atol=1e-6)
    np.testing.assert_allclose(batch.critic.targets, targets, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.sum(batch.critic.weight), 1.0, rtol=1e-6)
    # The actor's per-cell sums carry those advantages: their total is the weighted sum.
    total = np.sum(np.asarray(batch.actor.advantage_pos + batch.actor.advantage_neg))
    np.testing.assert_allclose(total, np.mean(advantages), rtol=1e-4, atol=1e-6)


def test_training_with_a_position_critic_learns_the_flowless_box():
    cfg = _position_cfg(n_envs=32, n_updates=160, curve_every=40)
    result = training.train(cfg, seeds=4, progress=False)
    nodes = np.asarray(result.state.critic.params["params"]["nodes"])
    assert nodes.shape == (4, 14 * 14, TINY["critic_hidden"])
    assert np.all(np.isfinite(np.asarray(result.arrival_time)))
    assert np.all(np.asarray(result.greedy.length) <= 6)
    # Refined, the critic is the same function on the finer lattice.
    fine = refine(result, 2, n_updates=2, progress=False)
    assert fine.config.critic_input == "position"
    assert fine.state.critic.params["params"]["nodes"].shape == (4, 27 * 27,
                                                                  TINY["critic_hidden"])


def test_a_bad_critic_input_is_refused():
    with pytest.raises(ValueError, match="critic_input"):
        _position_cfg(critic_input="pixels")
    continuous = dataclasses.replace(SMALL, n_headings=None)
    with pytest.raises(ValueError, match="critic_input='position'"):
        config.fast(continuous, critic_input="position")
