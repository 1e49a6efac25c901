import dataclasses
import functools

import jax
import jax.monitoring
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from apnjax import agents, config, env, evaluation, fields, preset, sharding, storage, training
from apnjax.agents import cell_batch, networks, optimiser, returns, rollouts
from apnjax.env import EnvParams

# No flow, 13 x 13 cells of 0.1, eight headings: the fastest path is the diagonal heading
# (action 1, 45 deg) from (0.45, 0.45) into the ball of radius 0.15 around (0.85, 0.85),
# 5 steps, arriving at exactly 0.4 sqrt(2) - 0.15.
SMALL = EnvParams(field=fields.linear(0.0), domain=(0.0, 1.3, 0.0, 1.3), start=(0.45, 0.45),
                  target=(0.85, 0.85), target_radius=0.15, dt=0.1, resolution=(13, 13),
                  n_headings=8, max_steps=30, charge_partial_step=True)
OPTIMAL_TIME = 0.4 * np.sqrt(2) - 0.15
TINY = dict(actor_hidden=(16, 8), critic_hidden=16, row_chunk=16)


def _fast(**changes):
    return config.fast(SMALL, **{**TINY, "n_envs": 16, "n_steps": 8, "n_updates": 4,
                                 "curve_every": 2, **changes})


def _paper(**changes):
    return config.paper(SMALL, **{**TINY, "n_updates": 4, "curve_every": 2,
                                  "episodes_per_update": 4, "episode_slots": 2, **changes})


def _is_key(x):
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _host(tree):
    return jax.tree.map(lambda x: np.asarray(jax.random.key_data(x) if _is_key(x) else x), tree)


def _leaves_equal(a, b):
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b, strict=True):
        if _is_key(x):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _leaves_close(a, b, rtol=1e-5, atol=1e-6):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if _is_key(x):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


# ----------------------------------------------------------------------------- targets


def test_discounted_returns_by_hand_and_dead_steps_are_zero():
    rewards = jnp.array([[-1.0, -1.0, 10.0, 123.0], [-2.0, 55.0, 66.0, 77.0]])
    live = jnp.arange(4) < jnp.array([3, 1])[:, None]
    to_go = returns.discounted_returns(rewards, live, 0.5)
    np.testing.assert_allclose(to_go, [[1.0, 4.0, 10.0, 0.0], [-2.0, 0.0, 0.0, 0.0]])


def test_gae_matches_a_python_loop():
    rng = np.random.default_rng(0)
    steps, envs, gamma, lam = 7, 3, 0.9, 0.8
    rewards, values, next_values = (rng.normal(size=(steps, envs)) for _ in range(3))
    dones = rng.random((steps, envs)) < 0.3
    advantages, targets = returns.gae(jnp.asarray(rewards), jnp.asarray(values),
                                       jnp.asarray(next_values), jnp.asarray(dones), gamma, lam)
    expected = np.zeros((steps, envs))
    following = np.zeros(envs)
    for t in reversed(range(steps)):
        keep = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_values[t] * keep - values[t]
        following = delta + gamma * lam * keep * following
        expected[t] = following
    np.testing.assert_allclose(advantages, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(targets, expected + values, rtol=1e-5, atol=1e-6)


def _random_variables(module, key):
    variables = module.init(key, jnp.int32(0))
    leaves, tree = jax.tree.flatten(variables)
    keys = jax.random.split(jax.random.fold_in(key, 1), len(leaves))
    return jax.tree.unflatten(tree, [x + 0.2 * jax.random.normal(k, x.shape)
                                     for k, x in zip(keys, leaves, strict=True)])


@functools.cache
def _nets_and_params(cfg, seed=0):
    nets = cell_batch.networks_for(cfg)
    keys = jax.random.split(jax.random.key(seed), 2)
    return nets, _random_variables(nets.actor, keys[0]), _random_variables(nets.critic, keys[1])


def test_paper_loss_by_hand_ignores_steps_after_the_end():
    cfg = _paper(discount=0.5, entropy_coef=0.0)
    nets, actor_params, critic_params = _nets_and_params(cfg)

    def episodes(garbage):
        # Episode 0: cells 5, 6, 7, length 3; episode 1: cell 5, length 1; the rest is junk.
        return rollouts.Episodes(
            cells=jnp.array([[5, 6, 7, garbage], [5, garbage, 9, 10]]),
            actions=jnp.array([[1, 2, 1, 3], [1, garbage % 8, 0, 4]]),
            rewards=jnp.array([[-1.0, -1.0, 10.0, 1e3 + garbage], [-2.0, 5.0, -9.0, 7.0]]),
            lengths=jnp.array([3, 1]), arrived=jnp.array([True, False]), iterations=jnp.int32(3),
        )

    def reference_loss(actor_vars, critic_vars):
        # Q by hand with discount 0.5: episode 0 (1, 4, 10), episode 1 (-2).
        cells = jnp.array([5, 6, 7, 5])
        actions = jnp.array([1, 2, 1, 1])
        q = jnp.array([1.0, 4.0, 10.0, -2.0])
        log_pi = jax.nn.log_softmax(nets.actor.apply(actor_vars, cells))[jnp.arange(4), actions]
        values = nets.critic.apply(critic_vars, cells)
        advantage = jax.lax.stop_gradient(q - values)
        policy = -(1 / 2) * jnp.sum(log_pi * advantage)
        critic = (1 / 2) * (jnp.sum((values[:3] - q[:3]) ** 2) / 3 + (values[3] - q[3]) ** 2)
        return policy + critic

    expected = jax.grad(reference_loss, argnums=(0, 1))(actor_params, critic_params)

    @jax.jit
    def gradients(episodes):
        batch = rollouts.monte_carlo_batch(episodes, nets.critic, critic_params, cfg)
        return cell_batch.cell_gradients(nets, actor_params, critic_params, batch, cfg)

    for garbage in (8, 150):
        grads = gradients(episodes(garbage))
        _leaves_close(grads, expected, rtol=1e-4, atol=1e-6)
    untouched = np.setdiff1d(np.arange(SMALL.n_cells), [5, 6, 7])
    assert not np.any(networks.table(grads[0])[untouched])
    assert not np.any(networks.table(grads[1])[untouched])


def test_a_monte_carlo_batch_refuses_a_ratio_clip():
    # Its loss takes the baseline V from the rows it updates: no sample's advantage sign is
    # known when the batch is summed per cell, and PPO's clip needs it.
    cfg = _paper()
    nets, actor_params, critic_params = _nets_and_params(cfg)
    episodes = rollouts.Episodes(cells=jnp.array([[5, 6]]), actions=jnp.array([[1, 2]]),
                                 rewards=jnp.array([[-1.0, 10.0]]), lengths=jnp.array([2]),
                                 arrived=jnp.array([True]), iterations=jnp.int32(2))
    batch = rollouts.monte_carlo_batch(episodes, nets.critic, critic_params, cfg)
    assert batch.baseline_weight is not None
    with pytest.raises(ValueError, match="ratio clip"):
        cell_batch.cell_gradients(nets, actor_params, critic_params, batch, _fast())


def _a2c(**changes):
    """The tiny fast configuration with synchronous A2C instead of PPO."""
    ppo = _fast(**changes).algorithm
    return config.replace(_fast(), algorithm=agents.A2C(
        **{f.name: getattr(ppo, f.name) for f in dataclasses.fields(agents.A2C)}))


@pytest.mark.parametrize("algorithm", ["PPO", "A2C"])
def test_loss_summed_per_cell_equals_the_per_sample_loss(algorithm):
    # PPO: the clipped surrogate; A2C: the plain policy gradient of the same GAE advantages.
    cfg = (_fast if algorithm == "PPO" else _a2c)(entropy_coef=0.05, clip_eps=0.1)
    nets, actor_params, critic_params = _nets_and_params(cfg)
    _, old_actor, _ = _nets_and_params(cfg, seed=1)  # the rollout policy differs: ratio != 1
    steps, envs = 6, 5
    keys = jax.random.split(jax.random.key(2), 4)
    obs = jax.random.randint(keys[0], (steps, envs), 20, 26)  # few cells: many repeats
    last_obs = jax.random.randint(keys[1], (envs,), 20, 26)
    actions = jax.random.randint(keys[2], (steps, envs), 0, 3)
    dones = jax.random.bernoulli(keys[3], 0.25, (steps, envs))
    rewards = jnp.where(dones, 5.0, -0.1)
    old_log_probs = jax.nn.log_softmax(nets.actor.apply(old_actor, obs))
    old_log_prob = jnp.take_along_axis(old_log_probs, actions[..., None], -1)[..., 0]
    zeros = jnp.zeros((steps, envs))
    trans = rollouts.Transitions(obs, actions, old_log_prob, rewards, dones, zeros, zeros, dones)

    def reference_loss(actor_vars, critic_vars):
        values_all = nets.critic.apply(critic_vars, jnp.concatenate([obs, last_obs[None]]))
        fixed = jax.lax.stop_gradient(values_all)
        algorithm_cfg = cfg.algorithm
        advantage, target = returns.gae(rewards, fixed[:-1], fixed[1:], dones,
                                         algorithm_cfg.discount, algorithm_cfg.gae_lambda)
        advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
        log_probs = jax.nn.log_softmax(nets.actor.apply(actor_vars, obs))
        log_pi = jnp.take_along_axis(log_probs, actions[..., None], -1)[..., 0]
        if algorithm == "PPO":
            ratio = jnp.exp(log_pi - old_log_prob)
            clipped = jnp.clip(ratio, 1 - algorithm_cfg.clip_eps, 1 + algorithm_cfg.clip_eps)
            surrogate = jnp.minimum(ratio * advantage, clipped * advantage)
        else:
            surrogate = log_pi * advantage
        entropy = -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)
        value_loss = jnp.mean((values_all[:-1] - target) ** 2)
        return -jnp.mean(surrogate) - algorithm_cfg.entropy_coef * jnp.mean(entropy) + value_loss

    expected = jax.grad(reference_loss, argnums=(0, 1))(actor_params, critic_params)

    @jax.jit
    def gradients(trans, last_obs):
        batch = rollouts.gae_batch(trans, last_obs, nets.critic, critic_params, cfg,
                                   keep_log_probs=algorithm == "PPO")
        return cell_batch.cell_gradients(nets, actor_params, critic_params, batch, cfg)

    _leaves_close(gradients(trans, last_obs), expected, rtol=1e-4, atol=1e-6)


# ----------------------------------------------------------------------------- rollout


def test_episode_collection_records_complete_episodes_in_a_slot_pool():
    cfg = _paper(episodes_per_update=5, episode_slots=2)
    nets, actor_params, _ = _nets_and_params(cfg)
    episodes = jax.jit(lambda k: rollouts.collect_episodes(k, nets.actor, actor_params, cfg))(
        jax.random.key(3))
    lengths = np.asarray(episodes.lengths)
    assert np.all(lengths >= 1) and np.all(lengths <= SMALL.max_steps)
    # Two slots share five episodes: at least sum / 2 and at most sum loop iterations.
    assert lengths.sum() / 2 <= int(episodes.iterations) <= lengths.sum()
    step = jax.jit(env.step)
    for i, length in enumerate(lengths):
        recorded = np.asarray(episodes.actions[i])
        obs, state = env.reset(jax.random.key(0), SMALL)
        for t in range(length):
            assert int(episodes.cells[i, t]) == int(obs)
            obs, state, reward, terminated, truncated, info = step(
                jax.random.key(0), state, jnp.int32(recorded[t]), SMALL)
            assert float(episodes.rewards[i, t]) == pytest.approx(float(reward), abs=1e-6)
        assert bool(terminated | truncated)
        assert bool(episodes.arrived[i]) == bool(info["arrived"])
        assert not np.any(np.asarray(episodes.rewards[i, length:]))



# ----------------------------------------------------------------------------- optimiser


# Compiled once per configuration (the batch and the states are arguments): eagerly, each
# batch and each optimiser step cost seconds of op-by-op dispatch.
_COMPILED = {}


def _compiled(kind, cfg, make):
    if (kind, cfg) not in _COMPILED:
        _COMPILED[kind, cfg] = jax.jit(make(cell_batch.networks_for(cfg)))
    return _COMPILED[kind, cfg]


def _one_step(cfg, batch, states=None):
    """One optimiser step of both networks from ``states`` (default: fresh ones)."""
    if states is None:
        _, actor_params, critic_params = _nets_and_params(cfg)

        def fresh(nets):
            def init(a, c):
                return tuple(optimiser.init_network(module, jax.random.key(0), cfg)._replace(
                    params=params) for module, params in ((nets.actor, a), (nets.critic, c)))
            return init
        states = _compiled("init", cfg, fresh)(actor_params, critic_params)
    step = _compiled("step", cfg, lambda nets: lambda a, c, b: optimiser.optimise(
        nets, a, c, b, cfg, None))
    return step(*states, batch)


def _batch_over(cells, cfg, seed):
    """A paper batch whose single long episode visits ``cells``."""
    _, _, critic_params = _nets_and_params(cfg)

    def make(nets):
        def batch(cells, rewards, actions, critic_params):
            n = cells.shape[0]
            episodes = rollouts.Episodes(cells[None], actions, rewards, jnp.array([n]),
                                         jnp.array([False]), jnp.int32(n))
            return rollouts.monte_carlo_batch(episodes, nets.critic, critic_params, cfg)
        return batch

    n = len(cells)
    rewards = jax.random.normal(jax.random.key(seed), (1, n))
    actions = jax.random.randint(jax.random.key(seed + 1), (1, n), 0, 8)
    return _compiled("batch", cfg, make)(jnp.asarray(cells), rewards, actions, critic_params)


@pytest.mark.parametrize("clip", [None, 0.05])
def test_lazy_rows_equal_dense_adam_when_every_row_is_visited(clip):
    env_params = dataclasses.replace(SMALL, resolution=(3, 3), max_steps=12)
    dense = config.paper(env_params, **{**TINY, "row_chunk": 4}, row_updates="dense",
                         max_grad_norm=clip, actor_lr=1e-2, critic_lr=1e-2)
    batches = [_batch_over([0, 1, 2, 3, 4, 5, 6, 7, 8, 4, 2, 0], dense, seed=5),
               _batch_over([8, 7, 6, 5, 4, 3, 2, 1, 0, 1, 1, 1], dense, seed=9)]

    def two_steps(cfg):
        states = None
        for batch in batches:
            states = _one_step(cfg, batch, states)
        return states

    dense_states = two_steps(dense)
    lazy_states = two_steps(config.replace(dense, row_updates="lazy"))
    for d, z in zip(dense_states, lazy_states, strict=True):
        _leaves_close(d.params, z.params, rtol=1e-6, atol=1e-7)
        dense_nu = optax.tree_utils.tree_get(d.opt_state, "nu")
        np.testing.assert_allclose(z.table_moments.nu, networks.table(dense_nu), rtol=1e-5)
    if clip is not None:  # the clip acted (Adam's second step sees the gradients' ratio)
        unclipped = two_steps(config.replace(dense, max_grad_norm=None))
        assert not np.allclose(networks.table(unclipped[0].params),
                               networks.table(dense_states[0].params))


def test_lazy_rows_leave_unvisited_rows_alone_unlike_dense_momentum():
    env_params = dataclasses.replace(SMALL, resolution=(3, 3), max_steps=12)
    dense = config.paper(env_params, **{**TINY, "row_chunk": 4}, row_updates="dense",
                         actor_lr=1e-2, critic_lr=1e-2)
    lazy = config.replace(dense, row_updates="lazy")
    first = _batch_over([0, 1, 2, 3, 4, 5, 6, 7, 8, 0, 1, 2], dense, seed=6)
    second = _batch_over([0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1], dense, seed=7)
    for cfg, moves in ((lazy, False), (dense, True)):
        after_first = _one_step(cfg, first)
        after_second = _one_step(cfg, second, after_first)
        for one, two in zip(after_first, after_second, strict=True):
            rows_one, rows_two = networks.table(one.params), networks.table(two.params)
            assert not np.allclose(rows_one[:2], rows_two[:2])  # visited rows move
            assert np.allclose(rows_one[2:], rows_two[2:]) != moves


def _settled(cfg, states):
    return _compiled("settle", cfg, lambda nets: lambda a, c: optimiser.settle_pair(a, c, cfg))(
        *states)


@pytest.mark.parametrize(("clip", "eps"), [(None, 1e-8), (0.05, 1e-8), (None, 1e-3)])
def test_deferred_rows_equal_dense_adam_when_rows_are_skipped(clip, eps):
    env_params = dataclasses.replace(SMALL, resolution=(3, 3), max_steps=12)
    dense = config.paper(env_params, **{**TINY, "row_chunk": 4}, row_updates="dense",
                         max_grad_norm=clip, actor_lr=1e-2, critic_lr=1e-2,
                         final_lr_fraction=0.5, adam_eps=eps)
    deferred = config.replace(dense, row_updates="deferred")
    visits = [[0, 1, 2, 3, 4, 5, 6, 7, 8, 0, 1, 2], [0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1],
              [5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5], [2, 3, 2, 3, 2, 3, 2, 3, 2, 3, 2, 3],
              [8, 7, 6, 5, 4, 3, 2, 1, 0, 1, 1, 1]]
    batches = [_batch_over(cells, dense, seed=20 + i) for i, cells in enumerate(visits)]
    dense_states = deferred_states = None
    for batch in batches:
        dense_states = _one_step(dense, batch, dense_states)
        deferred_states = _one_step(deferred, batch, deferred_states)
        settled = _settled(deferred, deferred_states)
        for d, z in zip(dense_states, settled, strict=True):
            # Clipped, some gradients are as small as Adam's eps, where the deferred steps
            # take eps at a row's first missed step: up to 0.2% of a step (lr 1e-2). An eps
            # of 1e-3 is near the moments' root while the bias corrections still change
            # fast: up to 6% of a step here over the five batches (10%: the tolerance),
            # against 43% after the first batch if the catch-up ignored the eps.
            atol = 1e-3 if eps != 1e-8 else 1e-7 if clip is None else 2e-5
            _leaves_close(d.params, z.params, rtol=2e-5, atol=atol)
            dense_mu = networks.table(optax.tree_utils.tree_get(d.opt_state, "mu"))
            # float32 sums in another order: an entry near zero may differ by ~1e-8 (seen on
            # one AMD EPYC), so the absolute tolerance is scaled to the table's entries.
            # (With eps 1e-3 the gradients are taken at rows that differ as above.)
            scale = 1.0 if eps == 1e-8 else 100.0
            np.testing.assert_allclose(z.table_moments.mu, dense_mu, rtol=1e-5 * scale,
                                       atol=1e-6 * scale * float(np.abs(dense_mu).max()))
    if eps != 1e-8:  # the eps reached the optimiser: the default's steps differ
        default = _one_step(config.replace(dense, adam_eps=1e-8), batches[0], None)
        first = _one_step(dense, batches[0], None)
        assert not np.allclose(networks.table(default[0].params),
                               networks.table(first[0].params), rtol=1e-4, atol=0)
    # Rows 6-8 were skipped for three steps: dense momentum moved them, and so did deferred.
    lazy_states = None
    for batch in batches[:4]:
        lazy_states = _one_step(config.replace(dense, row_updates="lazy"), batch, lazy_states)
    assert not np.allclose(networks.table(lazy_states[0].params)[6:],
                           networks.table(_settled(deferred, deferred_states)[0].params)[6:])


def test_deferred_rows_are_read_as_dense_adam_holds_them():
    env_params = dataclasses.replace(SMALL, resolution=(3, 3), max_steps=12)
    cfg = config.paper(env_params, **{**TINY, "row_chunk": 4}, row_updates="deferred",
                       actor_lr=1e-2, critic_lr=1e-2)
    nets = cell_batch.networks_for(cfg)
    states = None
    for i, cells in enumerate([[0, 1, 2, 3, 4, 5, 6, 7, 8, 0, 1, 2], [0, 1] * 6]):
        states = _one_step(cfg, _batch_over(cells, cfg, seed=40 + i), states)
    current = optimiser.current_pair(*states, cfg)
    settled = _settled(cfg, states)
    cells = jnp.arange(9)
    table_now = networks.table(states[0].params)
    assert not np.allclose(table_now[2:], networks.table(settled[0].params)[2:])
    np.testing.assert_allclose(nets.actor.apply(current[0], cells),
                               nets.actor.apply(settled[0].params, cells), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(nets.critic.apply(current[1], cells),
                               nets.critic.apply(settled[1].params, cells), rtol=1e-6, atol=1e-7)
    # Settling again changes nothing but rounding: the rows are already caught up.
    again = _settled(cfg, settled)
    _leaves_close(again[0].params, settled[0].params, rtol=1e-6, atol=1e-9)


# ----------------------------------------------------------------------------- training


@pytest.mark.parametrize("mode", ["fast", pytest.param("paper", marks=pytest.mark.slow),
                                  pytest.param("a2c", marks=pytest.mark.slow)])
def test_small_flowless_box_learns_the_straight_path(mode):
    if mode == "fast":
        cfg = _fast(n_envs=32, n_updates=160, curve_every=40)
    elif mode == "a2c":
        cfg = config.replace(_a2c(), n_envs=32, n_updates=320, curve_every=40)
    else:
        cfg = _paper(n_updates=600, curve_every=200, episodes_per_update=10, episode_slots=5,
                     actor_lr=3e-3, critic_lr=3e-3, row_updates="lazy")
    result = training.train(cfg, seeds=4, progress=False)
    times = np.asarray(result.arrival_time)
    steps = np.asarray(result.greedy.length)
    # Every greedy path arrives, no faster than physics allows, and at most one step slower
    # than the straight 5-step path; most seeds find the straight path itself.
    assert np.all(np.isfinite(times)) and np.all(times >= OPTIMAL_TIME - 1e-4)
    assert np.all(steps <= 6) and np.sum(steps == 5) >= 2, steps
    assert np.min(times) == pytest.approx(OPTIMAL_TIME, abs=1e-4)
    curves = result.curves
    assert curves.update.shape == (4, cfg.n_updates // cfg.curve_every)
    np.testing.assert_array_equal(curves.update[0], np.arange(1, curves.update.shape[1] + 1)
                                  * cfg.curve_every)
    assert np.all(np.diff(np.asarray(curves.episodes), axis=1) > 0)
    live = np.asarray(curves.live_fraction)
    assert np.all((live > 0) & (live <= 1))
    # The kept best policy is the curve point of the soonest greedy arrival (the first of
    # equals), and its own greedy flight arrives at that time.
    curve_times = np.asarray(curves.greedy_time)
    best = result.state.best
    np.testing.assert_array_equal(np.asarray(best.time), curve_times.min(axis=1))
    first = np.argmin(curve_times, axis=1)
    np.testing.assert_array_equal(np.asarray(best.update), np.asarray(curves.update)[0, first])
    flown = evaluation.evaluate(result, policy="best")
    np.testing.assert_allclose(np.asarray(flown.arrival_time), np.asarray(best.time), rtol=1e-6)
    summary = evaluation.summarize(result, OPTIMAL_TIME, policy="best")
    assert summary.median_time == pytest.approx(float(np.median(curve_times.min(axis=1))))


# The tests below share one fast and one paper configuration and two seeds, so that most
# of them reuse the same compiled programs.


def test_same_key_same_result_bit_for_bit_and_other_keys_differ():
    cfg = _paper()
    first = training.train(cfg, seeds=2, key=7, progress=False)
    again = training.train(cfg, seeds=2, key=7, progress=False)
    _leaves_equal((first.state, first.curves, first.greedy), (again.state, again.curves,
                                                               again.greedy))
    other = training.train(cfg, seeds=2, key=8, progress=False)
    assert not np.array_equal(networks.table(first.params), networks.table(other.params))


@pytest.mark.parametrize("mode", ["fast", "paper",
                                  pytest.param("a2c", marks=pytest.mark.slow)])
def test_vmap_over_seeds_equals_a_loop_over_seeds(mode):
    cfg = {"fast": _fast, "paper": _paper, "a2c": _a2c}[mode]()
    together = training.train(cfg, seeds=2, key=1, progress=False)
    keys = jax.random.split(jax.random.key(1), 2)
    one_seed = jax.jit(training.make_train(cfg))
    for i in range(2):
        state, curves, greedy = one_seed(keys[i])
        alone = jax.tree.map(lambda x, i=i: x[i], (together.state, together.curves,
                                                   together.greedy))
        # Only the count of simulated steps may differ: vmapped, every seed's episode loop
        # runs as long as the slowest seed's.
        alone_state, alone_curves, alone_greedy = alone
        _leaves_close((state._replace(simulated_steps=0), curves._replace(live_fraction=0),
                       greedy), (alone_state._replace(simulated_steps=0),
                                 alone_curves._replace(live_fraction=0), alone_greedy))
        assert int(alone_state.simulated_steps) >= int(state.simulated_steps)


@pytest.mark.parametrize("mode", ["fast", "paper"])
def test_the_optimiser_seed_after_seed_equals_all_seeds_together(mode):
    # Lazy (fast) and deferred (paper) rows. Three seeds visit different numbers of distinct
    # cells, so the vmapped optimiser pads the others' chunks to the widest one's.
    cfg = {"fast": _fast, "paper": _paper}[mode](row_chunk=8)
    together = training.train(config.replace(cfg, seed_optimiser="vmap"), seeds=3, key=2,
                              progress=False)
    in_turn = training.train(config.replace(cfg, seed_optimiser="loop"), seeds=3, key=2,
                             progress=False)
    _leaves_close((together.state._replace(simulated_steps=0), together.curves, together.greedy),
                  (in_turn.state._replace(simulated_steps=0), in_turn.curves, in_turn.greedy))
    assert not np.array_equal(networks.table(in_turn.params)[0],
                              networks.table(in_turn.params)[1])


def test_the_optimiser_seed_after_seed_needs_row_updates_of_cell_tables():
    with pytest.raises(ValueError, match="seed_optimiser='loop'"):
        config.replace(_fast(), row_updates="dense", seed_optimiser="loop")
    with pytest.raises(ValueError, match="seed_optimiser='loop'"):
        config.replace(_fast(), critic_input="position", seed_optimiser="loop")


def test_auto_runs_the_optimiser_seed_after_seed_for_wide_rows_on_one_device():
    mesh = sharding.seed_mesh(2)

    def loops(cfg):
        return training._seed_after_seed(training._init(jax.random.key(0), cfg), cfg, mesh)

    assert loops(_fast(critic_hidden=training._LOOP_WIDTH))
    assert not loops(_fast())  # rows of 16 floats
    assert not loops(_fast(critic_hidden=training._LOOP_WIDTH, row_updates="dense"))
    assert loops(_fast(seed_optimiser="loop")) and not loops(_paper(seed_optimiser="vmap"))


@pytest.mark.parametrize("mode", ["fast", "paper", "paper, optimiser seed after seed"])
def test_seeds_in_groups_equal_all_seeds_at_once_and_resume_from_checkpoints(
        mode, tmp_path, monkeypatch):
    cfg = _fast() if mode == "fast" else _paper(
        seed_optimiser="loop" if "after" in mode else "vmap")
    at_once = training.train(cfg, seeds=5, key=3, progress=False)
    in_groups = config.replace(cfg, seeds_at_once=2)
    groups_run = []

    def counted(runner, *args, **kwargs):
        groups_run.append(len(runner.update))
        return run_seeds(runner, *args, **kwargs)

    run_seeds = training._run_seeds
    monkeypatch.setattr(training, "_run_seeds", counted)
    grouped = training.train(in_groups, seeds=5, key=3, progress=False,
                             checkpoint_dir=tmp_path, checkpoint_every=2)
    assert groups_run == [2, 2, 1] * 2  # two chunks
    # Only the count of simulated steps may differ: a group's episode loops run as long as
    # its own slowest seed's.
    _leaves_close((at_once.state._replace(simulated_steps=0), at_once.curves._replace(
        live_fraction=0), at_once.greedy), (grouped.state._replace(simulated_steps=0),
                                            grouped.curves._replace(live_fraction=0),
                                            grouped.greedy))
    assert grouped.curves.update.shape == (5, 2) and not np.array_equal(
        networks.table(grouped.params)[0], networks.table(grouped.params)[4])
    # The checkpoint after the first chunk, resumed in groups, finishes the same run.
    first = storage.load(storage.checkpoints(tmp_path)[0])
    assert int(first.state.update[0]) == 2
    _leaves_equal(training.resume(first, progress=False)[1:4], tuple(grouped)[1:4])
    assert groups_run == [2, 2, 1] * 3
    done = training.resume(grouped, progress=False)  # nothing left to run: joined again
    _leaves_equal(done[1:4], tuple(grouped)[1:4])


def test_joining_groups_frees_an_array_only_after_its_last_place():
    shared, alone = jnp.arange(3.0), jnp.arange(2.0)
    joined = training._joined([(shared, shared), (alone, alone)], free=True)
    np.testing.assert_array_equal(joined[0], [0.0, 1.0, 2.0, 0.0, 1.0])
    np.testing.assert_array_equal(joined[1], joined[0])
    assert shared.is_deleted() and alone.is_deleted()
    kept = jnp.ones(2)
    training._joined([(kept,), (kept,)])
    assert not kept.is_deleted()


def test_auto_runs_seeds_in_groups_for_wide_rows_on_one_device():
    mesh = sharding.seed_mesh(25)
    wide = _fast(critic_hidden=training._LOOP_WIDTH)
    size = training.SEEDS_AT_ONCE
    groups = -(-25 // size)
    assert training._group_sizes(wide, 25, mesh) == [25 // groups + (i < 25 % groups)
                                                      for i in range(groups)]
    assert sum(training._group_sizes(wide, 25, mesh)) == 25
    assert training._group_sizes(wide, size, mesh) == [size]
    assert training._group_sizes(_fast(), 25, mesh) == [25]  # rows of 16 floats
    assert training._group_sizes(config.replace(wide, seeds_at_once=25), 25, mesh) == [25]
    assert training._group_sizes(config.replace(_fast(), seeds_at_once=7), 25, mesh) == [
        7, 6, 6, 6]


def test_a_second_call_does_not_compile_again():
    cfg = _fast()
    compiles = []

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(event)

    training.train(cfg, seeds=2, progress=False)
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        training.train(cfg, seeds=2, key=3, progress=False)
        training.train(config.replace(cfg, actor_lr=1e-3), seeds=2, progress=False)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles == []


def test_sweep_equals_separate_train_calls_in_one_compilation():
    cfg = _fast()
    compiles = []

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        swept = training.sweep(cfg, seeds=2, key=4, progress=False, k=[0.0, 0.3, -0.2],
                               actor_lr=[3e-3, 1e-3, 2e-3])
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    sweep_compiles = len(compiles)
    assert [r.config.env.field.k for r in swept] == [0.0, 0.3, -0.2]
    for result in swept:
        alone = training.train(result.config, seeds=2, key=4, progress=False)
        _leaves_close((result.state, result.curves, result.greedy),
                      (alone.state, alone.curves, alone.greedy))
    # The sweep's chunk program compiled once, whatever the number of values.
    compiles.clear()
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        training.sweep(cfg, seeds=2, key=4, progress=False, k=[0.1, 0.2, 0.4],
                       actor_lr=[1e-3, 1e-3, 1e-3])
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles == [] and sweep_compiles >= 1


def test_stop_after_then_resume_equals_an_uninterrupted_run():
    cfg = _fast()
    whole = training.train(cfg, seeds=2, progress=False)
    part = training.train(cfg, seeds=2, progress=False, stop_after=2)
    assert int(part.state.update[0]) == 2 and part.curves.update.shape == (2, 1)
    kept = _host(part.state)
    finished = training.resume(part, progress=False)
    _leaves_equal((finished.state, finished.curves, finished.greedy),
                  (whole.state, whole.curves, whole.greedy))
    _leaves_equal(_host(part.state), kept)  # resume leaves its input intact


def test_paper_training_with_deferred_rows_equals_dense_adam_and_resumes_exactly():
    # The rollouts read deferred rows through the actor's "deferred" collection, the batch
    # through the trainer's gathers, and every chunk ends settled: the run is dense Adam's.
    dense = _paper(n_updates=6, curve_every=3, actor_lr=3e-2, critic_lr=3e-2,
                   final_lr_fraction=0.5)
    deferred = config.replace(dense, row_updates="deferred")
    by_dense = training.train(dense, seeds=2, progress=False)
    whole = training.train(deferred, seeds=2, progress=False)
    np.testing.assert_array_equal(whole.curves.episodes, by_dense.curves.episodes)
    np.testing.assert_allclose(whole.curves.mean_return, by_dense.curves.mean_return,
                               rtol=1e-5)
    for mine, theirs in ((whole.state.actor, by_dense.state.actor),
                         (whole.state.critic, by_dense.state.critic)):
        # Off by more than 1e-6 only where sqrt(nu) is within 100x of Adam's eps (measured:
        # the worst, 5e-5 = 0.15% of a step, at sqrt(nu) = 3e-8).
        _leaves_close(mine.params, theirs.params, rtol=1e-4, atol=1e-4)
    part = training.train(deferred, seeds=2, progress=False, stop_after=3)
    finished = training.resume(part, progress=False)
    _leaves_equal((finished.state, finished.curves), (whole.state, whole.curves))


def test_progress_bar_runs(capsys):
    training.train(_paper(), seeds=2, progress=True)
    assert "update" in capsys.readouterr().err


def test_recipes_give_the_paper_and_fast_configs():
    paper_cfg = config.as_config(preset("linear-I"))
    assert paper_cfg == config.paper(preset("linear-I"))
    assert isinstance(paper_cfg.algorithm, agents.EpisodicA2C) and paper_cfg.n_updates == 26_000
    assert (paper_cfg.algorithm.actor_lr, paper_cfg.algorithm.critic_lr) == (1e-4, 2e-4)
    assert paper_cfg.critic_width == 53 * 53 and paper_cfg.algorithm.actor_hidden == (250, 50)
    assert paper_cfg.algorithm.row_updates == "deferred"  # dense Adam, computed lazily
    assert paper_cfg.n_updates % paper_cfg.curve_every == 0
    # The paper's length is counted in episodes: fewer per update, more updates.
    assert config.paper(preset("linear-I"), episodes_per_update=5).n_updates == 52_000
    # A preset's time-out costs what leaving does (inferred, measured); an env is as given.
    assert paper_cfg.env.timeout_penalty == paper_cfg.env.boundary_penalty
    assert config.paper(preset("linear-I"), timeout_penalty_multiplier=0.0).env.timeout_penalty == 0
    assert config.paper(preset("linear-I").env).env.timeout_penalty_multiplier == 0.0
    assert config.fast(preset("linear-I")).env == preset("linear-I").env
    fast_cfg = config.fast(preset("linear-I"))
    assert isinstance(fast_cfg.algorithm, agents.PPO) and fast_cfg.algorithm.row_updates == "lazy"
    # The cell's actor is one hidden layer wide; a sense vector keeps the paper's (measured).
    assert fast_cfg.algorithm.actor_hidden == config.FAST_CELL_ACTOR == (64,)
    sensing = dataclasses.replace(preset("linear-I").env, observation=("position",))
    assert config.fast(sensing).algorithm.actor_hidden == (250, 50)
    noisy = dataclasses.replace(preset("linear-I").env, rotational_diffusion=0.3)
    assert config.fast(noisy).algorithm.actor_hidden == (250, 50)
    # Under noise four times the batch and twice the updates (measured); without noise the
    # recipe's 256 envs and 800 updates.
    assert config.fast(noisy).algorithm.n_envs == config.NOISY_ENVS == 1024
    assert config.fast(noisy).n_updates == config.NOISY_UPDATES == 1600
    assert (fast_cfg.algorithm.n_envs, fast_cfg.n_updates) == (256, 800)
    assert config.fast(noisy, n_updates=40).n_updates == 40
    assert config.fast(noisy, n_envs=64).algorithm.n_envs == 64
    # The greedy heading: nearest the mean in both recipes, with or without noise.
    assert (fast_cfg.greedy, config.fast(noisy).greedy, paper_cfg.greedy) == ("mean", "mean",
                                                                             "mean")
    assert config.paper(preset("linear-I"), greedy="mode").greedy == "mode"
    assert config.fast(preset("linear-I"), greedy="mode").greedy == "mode"
    assert config.fast(preset("linear-I"), actor_hidden=(250, 50)).algorithm.actor_hidden == (
        250, 50)
    assert config.recipe("fast", preset("linear-I")) == fast_cfg
    with pytest.raises(ValueError, match="recipe must be one of"):
        config.recipe("slow", preset("linear-I"))


def test_each_algorithm_has_its_own_settings():
    with pytest.raises(ValueError, match="EpisodicA2C configurations have no setting clip_eps"):
        _paper(clip_eps=0.1)
    with pytest.raises(ValueError, match="A2C configurations have no setting n_epochs"):
        config.replace(_fast(), algorithm=agents.A2C(), n_epochs=3)
    with pytest.raises(TypeError, match="algorithm must be one of"):
        config.TrainConfig(env=SMALL, algorithm=agents.Hyperparameters())
    a2c = config.replace(_fast(), algorithm=agents.A2C(n_envs=16, n_steps=8, **TINY))
    assert "clip_eps" not in config.sweepable(a2c) and "gae_lambda" in config.sweepable(a2c)
    assert a2c.adam_steps == a2c.n_updates and _fast().adam_steps == 2 * _fast().n_updates


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"n_updates": 10, "curve_every": 3}, "curve_every"),
        ({"episode_slots": 20}, "episode_slots"),
        ({"discount": 1.5}, "discount"),
        ({"adam_eps": 0.0}, "adam_eps"),
        ({"actor_lr": -1.0}, "actor_lr"),
        ({"mode": "slow"}, "no setting mode"),
        ({"row_updates": "sparse"}, "row_updates"),
        ({"critic_hidden": 0}, "critic_hidden"),
        ({"seed_optimiser": "pmap"}, "seed_optimiser"),
        ({"seeds_at_once": 0}, "seeds_at_once must be 'auto' or an integer >= 1"),
    ],
)
def test_config_rejects_bad_values(changes, message):
    with pytest.raises(ValueError, match=message):
        config.paper(SMALL, **changes)


@pytest.mark.parametrize("value", ["all", True, 2.0])
def test_config_rejects_a_group_size_of_another_type(value):
    with pytest.raises(TypeError, match="seeds_at_once must be 'auto' or an integer >= 1"):
        config.paper(SMALL, seeds_at_once=value)


def test_train_and_sweep_reject_bad_arguments():
    cfg = _paper()
    with pytest.raises(ValueError, match="seeds"):
        training.train(cfg, seeds=0, progress=False)
    with pytest.raises(ValueError, match="stop_after"):
        training.train(cfg, seeds=1, stop_after=3, progress=False)
    with pytest.raises(ValueError, match="cannot sweep"):
        training.sweep(cfg, seeds=1, n_envs=[1, 2])
    with pytest.raises(ValueError, match="equally long"):
        training.sweep(cfg, seeds=1, k=[0.1, 0.2], discount=[0.9])
    with pytest.raises(TypeError, match="TrainConfig"):
        training.train(SMALL, seeds=1)


def test_the_command_line_demo_still_works(capsys):
    from apnjax.cli import main

    assert main(["demo"]) == 0
    assert "constant heading" in capsys.readouterr().out


@pytest.mark.slow
def test_the_default_command_trains_and_prints_the_headline_figures(capsys, tmp_path):
    from apnjax.cli import main

    assert main(["train", "--seeds", "2", "--updates", "40", "--quiet", "--out",
                 str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "greedy paths reaching the target:" in out and "optimum 4.9405" in out
    assert "live agent-steps/s" in out and "saved to" in out
    assert "best greedy policies kept (result.best_params): " in out
    assert any(path.is_file() for path in tmp_path.rglob("*"))


def test_exploring_starts_draw_uniform_starts_outside_the_target():
    keys = jax.random.split(jax.random.key(0), 4000)
    for fraction in (0.0, 0.5, 1.0):
        cfg = _fast(exploring_starts=fraction)
        obs, states = jax.vmap(rollouts.episode_start, in_axes=(0, None))(keys, cfg)
        positions = np.asarray(states.position)
        moved = np.any(positions != np.asarray(SMALL.start, np.float32), axis=1)
        assert moved.mean() == pytest.approx(fraction * (1 - np.pi * 0.15**2 / 1.3**2),
                                             abs=0.03)
        assert np.all(np.linalg.norm(positions - np.asarray(SMALL.target), axis=1) > 0.15)
        assert np.all((positions >= 0.0) & (positions <= 1.3))
        np.testing.assert_array_equal(obs, jax.vmap(env.cell_index, in_axes=(0, None))(
            states.position, SMALL))
        np.testing.assert_array_equal(states.step, 0)


@pytest.mark.parametrize("make", [_fast, _paper])
def test_exploring_starts_train_and_evaluate_from_the_start(make):
    result = training.train(make(exploring_starts=1.0), seeds=2, progress=False)
    np.testing.assert_allclose(np.asarray(result.greedy.positions)[:, 0], [SMALL.start] * 2)
    assert np.all(np.asarray(result.curves.episodes) > 0)


def test_exploring_starts_must_be_a_fraction():
    with pytest.raises(ValueError, match=r"exploring_starts must lie in \[0, 1\]"):
        _fast(exploring_starts=1.5)


def test_reward_leaves_of_the_environment_are_replaced_and_swept_by_name():
    cfg = config.replace(_paper(), timeout_penalty_multiplier=1.0, discount=0.9)
    assert float(cfg.env.timeout_penalty_multiplier) == 1.0 and float(cfg.algorithm.discount) == 0.9
    assert "timeout_penalty_multiplier" in config.sweepable(cfg)
    swept = training.sweep(_paper(n_updates=2, curve_every=2), seeds=1, progress=False,
                           timeout_penalty_multiplier=[0.0, 1.0])
    assert [float(r.config.env.timeout_penalty_multiplier) for r in swept] == [0.0, 1.0]
