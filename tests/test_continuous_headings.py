"""Continuous headings (``EnvParams(n_headings=None)``): the environment, the Gaussian policy
head and training with it."""

import dataclasses
import math
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from test_train import SMALL, TINY

import apnjax
from apnjax import agents, analysis, config, env, storage, training
from apnjax.agents import cell_batch, policy_head, rollouts, sample_batch
from apnjax.baselines import qlearning

CONTINUOUS = dataclasses.replace(SMALL, n_headings=None)


def _fast(**changes):
    return config.fast(CONTINUOUS, **{**TINY, "n_envs": 16, "n_steps": 8, "n_updates": 4,
                                      "curve_every": 2, **changes})


def test_an_angle_steers_as_the_discrete_heading_of_that_angle():
    params = dataclasses.replace(apnjax.preset("linear-I").env, n_headings=None)
    discrete = apnjax.preset("linear-I").env
    assert params.continuous_headings and not discrete.continuous_headings
    assert params.action_dtype == jnp.float32 and discrete.action_dtype == jnp.int32
    _, state = env.reset(jax.random.key(0), params)
    for m in (0, 7, 31, 59):
        angle = jnp.float32(2 * np.pi * m / 60)
        moved = env.step(jax.random.key(0), state, angle, params)[1].position
        expected = env.step(jax.random.key(0), state, jnp.int32(m), discrete)[1].position
        np.testing.assert_allclose(np.asarray(moved), np.asarray(expected), atol=1e-6)
    # Any real angle: a turn more is the same heading.
    once = env.step(jax.random.key(0), state, jnp.float32(0.3), params)[1].position
    again = env.step(jax.random.key(0), state, jnp.float32(0.3 + 2 * np.pi), params)[1].position
    np.testing.assert_allclose(np.asarray(once), np.asarray(again), atol=1e-5)


def test_replay_and_the_accuracy_check_take_angles():
    angles = jnp.linspace(0.0, 1.0, CONTINUOUS.max_steps)
    flown = env.replay(CONTINUOUS, angles)
    assert flown.actions.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(flown.actions)[:int(flown.length)],
                               np.asarray(angles)[:int(flown.length)])
    check = env.integration_error(dataclasses.replace(CONTINUOUS, max_steps=20), sequences=2,
                                  refinement=4)
    assert check.end_distance.shape == (2,) and np.all(check.end_distance < 1e-3)


def test_the_gaussian_head_matches_scipy_and_its_samples():
    outputs = jnp.array([[1.0, 1.0, 0.0], [-2.0, 0.5, -3.0], [0.0, -1.0, -20.0]])
    dist = policy_head.distribution(outputs, CONTINUOUS)
    mean, log_std = np.asarray(dist[:, 0]), np.asarray(dist[:, 1])
    np.testing.assert_allclose(mean, np.arctan2([1.0, 0.5, -1.0], [1.0, -2.0, 0.0]), rtol=1e-6)
    # About s + log(pi) (pi radians at s = 0), never below the floor.
    floor = policy_head.MIN_LOG_STD
    np.testing.assert_allclose(log_std[:2], floor + np.log1p(np.exp(np.array([0.0, -3.0])
                                                                  + np.log(np.pi) - floor)),
                               rtol=1e-5)
    assert abs(log_std[0] - np.log(np.pi)) < 0.01 and abs(log_std[1] - (np.log(np.pi) - 3)) < 0.2
    assert log_std[2] > floor
    np.testing.assert_allclose(np.asarray(policy_head.greedy(outputs, CONTINUOUS)), mean,
                               rtol=1e-6)
    actions = jnp.array([0.3, 2.0, -1.5])
    np.testing.assert_allclose(
        np.asarray(policy_head.log_prob(dist, actions, CONTINUOUS)),
        stats.norm.logpdf(np.asarray(actions), mean, np.exp(log_std)), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(policy_head.entropy(dist, CONTINUOUS)),
                               stats.norm.entropy(mean, np.exp(log_std)), rtol=1e-5)
    # Samples: their own log-probability, and the distribution's moments.
    many = jnp.broadcast_to(dist[1], (20_000, 2))
    drawn, log_prob = policy_head.sample(jax.random.key(1), many, CONTINUOUS)
    np.testing.assert_allclose(np.asarray(log_prob),
                               np.asarray(policy_head.log_prob(many, drawn, CONTINUOUS)),
                               rtol=1e-5, atol=1e-5)
    sd = math.exp(log_std[1])
    assert abs(float(drawn.mean()) - mean[1]) < 4 * sd / math.sqrt(20_000)
    assert abs(float(drawn.std()) / sd - 1) < 0.03


def test_the_discrete_head_is_the_softmax():
    logits = jax.random.normal(jax.random.key(0), (5, SMALL.n_headings))
    dist = policy_head.distribution(logits, SMALL)
    np.testing.assert_allclose(np.asarray(jnp.exp(dist).sum(-1)), 1.0, rtol=1e-6)
    actions = jnp.array([0, 3, 7, 1, 2])
    np.testing.assert_allclose(np.asarray(policy_head.log_prob(dist, actions, SMALL)),
                               np.asarray(jax.nn.log_softmax(logits))[np.arange(5), actions],
                               rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(policy_head.greedy(logits, SMALL)),
                                  np.argmax(np.asarray(logits), -1))
    assert policy_head.output_size(SMALL) == 8 and policy_head.output_size(CONTINUOUS) == 3


def test_the_per_sample_policy_gradient_is_that_of_the_gaussian():
    cfg = config.replace(_fast(), algorithm=agents.A2C(**TINY, entropy_coef=0.0))
    nets = cell_batch.networks_for(cfg)
    key = jax.random.key(0)
    cells = jnp.array([3, 3, 40, 100])
    actor_params = nets.actor.init(key, cells[0])
    critic_params = nets.critic.init(jax.random.fold_in(key, 1), cells[0])
    actions = jnp.array([0.1, -2.0, 1.0, 3.0])
    advantages = jnp.array([1.0, -0.5, 2.0, 0.3])
    batch = sample_batch.SampleBatch(cells, actions, jnp.full(4, 0.25), advantages,
                                     jnp.zeros(4), None)
    actor_grad, _ = sample_batch.sample_gradients(nets, actor_params, critic_params, batch, cfg)

    def by_hand(params):
        out = nets.actor.apply(params, cells)
        mean = jnp.arctan2(out[:, 1], out[:, 0])
        floor = policy_head.MIN_LOG_STD
        sd = jnp.exp(floor + jax.nn.softplus(out[:, 2] + jnp.log(jnp.pi) - floor))
        log_prob = jax.scipy.stats.norm.logpdf(actions, mean, sd)
        return -jnp.sum(0.25 * advantages * log_prob)

    for ours, theirs in zip(jax.tree.leaves(actor_grad),
                            jax.tree.leaves(jax.grad(by_hand)(actor_params)), strict=True):
        np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("algorithm", ["PPO", "A2C"])
def test_training_with_continuous_headings_runs_and_flies_its_angles(algorithm, tmp_path):
    cfg = _fast()
    assert cfg.algorithm.row_updates == "dense"  # the fast recipe picks it
    if algorithm == "A2C":
        cfg = config.replace(cfg, algorithm=agents.A2C(**TINY, n_envs=16, n_steps=8))
    result = training.train(cfg, seeds=2, progress=False)
    assert result.greedy.actions.dtype == jnp.float32
    # The greedy path is the mean angle of each visited cell, flown by the environment.
    actor = cell_batch.networks_for(cfg).actor
    params = jax.tree.map(lambda x: x[0], result.params)
    greedy = jax.tree.map(lambda x: x[0], result.greedy)
    live = np.asarray(greedy.live)
    cells = jax.vmap(lambda p: env.cell_index(p, CONTINUOUS))(greedy.positions[:-1])
    means = policy_head.greedy(actor.apply(params, cells), CONTINUOUS)
    np.testing.assert_allclose(np.asarray(greedy.actions)[live], np.asarray(means)[live],
                               rtol=1e-5, atol=1e-6)
    replayed = env.replay(CONTINUOUS, greedy.actions)
    np.testing.assert_allclose(np.asarray(replayed.positions), np.asarray(greedy.positions),
                               atol=1e-5)
    evaluation = apnjax.evaluate(result)
    assert evaluation.reflown_time.shape == (2,)
    assert analysis.policy_headings(result, 1).shape == CONTINUOUS.resolution
    # Saved and loaded bit for bit.
    path = tmp_path / "continuous.apnjax"
    storage.save(result, path)
    again = storage.load(path)
    assert again.config.env.n_headings is None
    for a, b in zip(jax.tree.leaves(result.greedy), jax.tree.leaves(again.greedy), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_papers_episodic_a2c_takes_continuous_headings():
    cfg = config.paper(CONTINUOUS, **TINY, n_updates=4, curve_every=2, episodes_per_update=4,
                       episode_slots=2)
    assert cfg.algorithm.row_updates == "dense"
    result = training.train(cfg, seeds=2, progress=False)
    assert result.greedy.actions.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(result.curves.mean_length)))


def test_the_episodes_kept_per_sample_give_the_cell_batchs_gradients():
    # Discrete headings, both ways: the per-sample Monte-Carlo batch (what continuous
    # headings use) and the batch summed per (cell, action) have the same gradients.
    cfg = config.paper(SMALL, **TINY, episodes_per_update=4, episode_slots=2,
                       row_updates="dense")
    nets = cell_batch.networks_for(cfg)
    key = jax.random.key(3)
    actor_params = nets.actor.init(key, jnp.int32(0))
    critic_params = nets.critic.init(jax.random.fold_in(key, 1), jnp.int32(0))
    episodes = rollouts.collect_episodes(jax.random.fold_in(key, 2), nets.actor, actor_params,
                                         cfg)
    per_cell = rollouts.monte_carlo_batch(episodes, nets.critic, critic_params, cfg)
    grads = cell_batch.cell_gradients(nets, actor_params, critic_params, per_cell, cfg)
    with mock.patch.object(sample_batch, "per_sample", lambda env_params: True):
        samples = rollouts.monte_carlo_batch(episodes, nets.critic, critic_params, cfg)
    assert isinstance(samples, sample_batch.SampleBatch)
    again = sample_batch.sample_gradients(nets, actor_params, critic_params, samples, cfg)
    for ours, theirs in zip(jax.tree.leaves(again), jax.tree.leaves(grads), strict=True):
        np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), rtol=2e-4, atol=1e-7)


def test_what_cannot_take_continuous_headings_says_so():
    with pytest.raises(ValueError, match="trains with A2C or PPO"):
        config.paper(dataclasses.replace(CONTINUOUS, observation=("position",)))
    with pytest.raises(ValueError, match="use row_updates='dense'"):
        config.replace(config.fast(CONTINUOUS), row_updates="lazy")
    with pytest.raises(ValueError, match="tabular Q-learning chooses among discrete"):
        qlearning.make_train(CONTINUOUS, 10)
    with pytest.raises(ValueError, match="n_headings must be an integer >= 2"):
        dataclasses.replace(SMALL, n_headings=1)


def test_gym_and_gymnax_offer_a_box_of_angles():
    from apnjax.gym import NavigationEnv

    gym_env = NavigationEnv(CONTINUOUS)
    assert gym_env.action_space.shape == (1,)
    gym_env.reset(seed=0)
    _, _, _, _, info = gym_env.step(np.array([np.pi / 4], np.float32))
    expected = env.step(jax.random.key(0), env.reset(jax.random.key(0), CONTINUOUS)[1],
                        jnp.float32(np.pi / 4), CONTINUOUS)[1].position
    np.testing.assert_allclose(info["position"], np.asarray(expected), rtol=1e-5)
    with pytest.raises(ValueError, match="heading angle in"):
        gym_env.step(np.array([4.0], np.float32))
    pytest.importorskip("gymnax")
    from apnjax.gymnax import GymnaxNavigation

    gymnax_env = GymnaxNavigation(CONTINUOUS)
    assert gymnax_env.num_actions == 1 and gymnax_env.action_space().shape == ()
    _, state = gymnax_env.reset(jax.random.key(0))
    gymnax_env.step(jax.random.key(1), state, jnp.float32(0.5))
