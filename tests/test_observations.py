"""Observations beyond the cell (the field's peers' senses), random starts, and training
networks of a sense vector."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import apnjax
from apnjax import config, env, evaluation, obstacles
from apnjax.agents import cell_batch, sample_batch

ALL_SENSES = ("position", "flow", "flow_gradient", "target", "time")


def _crossing(**changes):
    return dataclasses.replace(apnjax.preset("taylor-green").env, **changes)


def test_each_sense_matches_its_closed_form():
    params = _crossing(observation=ALL_SENSES)
    assert params.observation_size == 11 and not params.sees_cell
    r, t = np.array([0.7, 1.9]), 2.5
    state = env.EnvState(jnp.asarray(r, jnp.float32), jnp.int32(25), jnp.float32(t))
    obs = np.asarray(env.observe(state, params))
    U, L, cell = 0.8, 1.0, 0.1
    a, b = np.pi * r / L
    flow = U * np.array([np.sin(a) * np.cos(b), -np.cos(a) * np.sin(b)])
    jacobian = U * np.pi / L * np.array([[np.cos(a) * np.cos(b), -np.sin(a) * np.sin(b)],
                                         [np.sin(a) * np.sin(b), -np.cos(a) * np.cos(b)]])
    expected = np.concatenate([
        2 * r / 3.0 - 1,                                   # position over [0, 3]^2
        flow,                                              # v0 = 1
        (jacobian * cell).ravel(),                         # change across one cell
        (np.array([2.75, 2.75]) - r) / np.hypot(3.0, 3.0),  # target vector
        [t / (120 * 0.1)],                                 # time over the episode limit
    ])
    np.testing.assert_allclose(obs, expected, rtol=1e-5, atol=1e-6)
    # The default is the paper's cell index, unchanged.
    cell_params = _crossing()
    assert cell_params.sees_cell and cell_params.observation_size == 1
    assert int(env.observe(state, cell_params)) == int(env.cell_index(state.position,
                                                                      cell_params))


def test_an_unsteady_flow_is_sensed_at_the_current_time():
    params = dataclasses.replace(apnjax.preset("double-gyre").env, observation=("flow",))
    gyre = params.field
    point = jnp.array([0.4, 0.3])
    for t in (0.0, 2.5):
        state = env.EnvState(point, jnp.int32(0), jnp.float32(t))
        np.testing.assert_allclose(np.asarray(env.observe(state, params)),
                                   np.asarray(gyre(point, t)), rtol=1e-6)
    # reset and step return the senses.
    obs, state = env.reset(jax.random.key(0), params)
    assert obs.shape == (2,) and obs.dtype == jnp.float32
    obs, *_ = env.step(jax.random.key(0), state, jnp.int32(0), params)
    assert obs.shape == (2,)


def test_bad_observations_and_start_boxes_are_clear_errors():
    with pytest.raises(ValueError, match="observation must be one of"):
        _crossing(observation=("smell",))
    with pytest.raises(ValueError, match="'cell' .* stands alone"):
        _crossing(observation=("cell", "flow"))
    with pytest.raises(ValueError, match="in the order"):
        _crossing(observation=("target", "flow"))
    with pytest.raises(ValueError, match="start_box .* must lie inside the domain"):
        _crossing(start_box=(-1.0, 1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="x_max > x_min"):
        _crossing(start_box=(1.0, 0.5, 0.0, 1.0))
    senses = _crossing(observation=("flow", "target"))
    with pytest.raises(ValueError, match="trains with A2C or PPO"):
        config.paper(senses)
    with pytest.raises(ValueError, match="row_updates='dense'"):
        config.replace(config.fast(senses), row_updates="lazy")


def test_random_starts_fill_their_box_and_avoid_the_target_and_obstacles():
    detour = apnjax.preset("cylinder-detour").env
    box = (-1.0, 1.0, -1.0, 1.0)  # around the cylinder (radius 0.5)
    params = dataclasses.replace(detour, start_box=box, observation=("position",))
    keys = jax.random.split(jax.random.key(3), 2000)
    obs, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    points = np.asarray(states.position)
    assert np.all((points >= -1.0) & (points <= 1.0))
    assert np.all(np.linalg.norm(points, axis=1) > 0.5)  # never inside the cylinder
    assert np.ptp(points[:, 0]) > 1.8 and np.ptp(points[:, 1]) > 1.8  # they fill the box
    # The position sense scales the domain [-3, 3] x [-2, 2] to [-1, 1]^2.
    np.testing.assert_allclose(np.asarray(obs), points / [3.0, 2.0], rtol=1e-5, atol=1e-6)
    # The same key gives the same start; without a box the start is fixed.
    again = env.reset(keys[0], params)[1].position
    np.testing.assert_array_equal(np.asarray(again), points[0])
    fixed = jax.vmap(env.reset, in_axes=(0, None))(keys[:5], detour)[1].position
    assert np.all(np.asarray(fixed) == np.asarray(detour.start, np.float32))
    # A box inside an obstacle falls back to the fixed start.
    inside = dataclasses.replace(detour, start_box=(-0.1, 0.1, -0.1, 0.1),
                                 obstacles=(obstacles.disc((0.0, 0.0), 0.5),))
    assert np.allclose(np.asarray(env.reset(keys[0], inside)[1].position), inside.start)


def test_random_targets_fill_their_box_clear_of_obstacles_and_the_start():
    detour = apnjax.preset("cylinder-detour").env
    radius = float(detour.target_radius)
    params = dataclasses.replace(detour, target_box=(-1.0, 1.0, -1.0, 1.0),
                                 observation=("target",))
    keys = jax.random.split(jax.random.key(4), 2000)
    obs, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    targets = np.asarray(states.target)
    assert np.all((targets >= -1.0) & (targets <= 1.0))
    assert np.all(np.linalg.norm(targets, axis=1) > 0.5 + radius)  # the ball clears the disc
    assert np.ptp(targets[:, 0]) > 1.8 and np.ptp(targets[:, 1]) > 1.8
    np.testing.assert_array_equal(np.asarray(states.position), [params.start] * 2000)
    # The sense points at the episode's own target.
    np.testing.assert_allclose(np.asarray(obs), (targets - np.asarray(params.start))
                               / np.hypot(6.0, 4.0), rtol=1e-5, atol=1e-6)
    # With random starts too, each start lies outside its own episode's ball.
    both = dataclasses.replace(params, start_box=(-3.0, 3.0, -2.0, 2.0))
    states = jax.vmap(env.reset, in_axes=(0, None))(keys, both)[1]
    assert np.all(np.linalg.norm(np.asarray(states.position - states.target), axis=1) > radius)
    # Where no start of a tiny box clears the drawn target, the episode is the fixed pair.
    cramped = dataclasses.replace(both, start_box=(-2.3, -2.29, -0.005, 0.005),
                                  target_box=(-2.3, -2.29, -0.005, 0.005), start=(-2.3, 0.0),
                                  target=(2.5, 0.0))
    pair = env.reset(keys[0], cramped)[1]
    np.testing.assert_array_equal(np.asarray(pair.position), np.float32(cramped.start))
    np.testing.assert_array_equal(np.asarray(pair.target), np.float32(cramped.target))
    # A step towards a carried target is the step of an environment whose target it is.
    state = jax.tree.map(lambda x: x[7], states)
    moved = dataclasses.replace(detour, target=tuple(np.asarray(state.target).tolist()),
                                observation=("target",))
    plain = env.EnvState(state.position, state.step, state.time)
    for action in range(0, 60, 7):
        carried = env.step(jax.random.key(0), state, jnp.int32(action), both)
        fixed = env.step(jax.random.key(0), plain, jnp.int32(action), moved)
        np.testing.assert_array_equal(np.asarray(carried[1].target), np.asarray(state.target))
        carried = (carried[0], carried[1]._replace(target=None), *carried[2:])
        for left, right in zip(jax.tree.leaves(carried), jax.tree.leaves(fixed), strict=True):
            np.testing.assert_array_equal(np.asarray(left), np.asarray(right))
    # A fixed-target state carries no extra leaf (its programs are unchanged).
    assert len(jax.tree.leaves(env.reset(keys[0], detour)[1])) == 3
    with pytest.raises(ValueError, match="add 'target' to observation"):
        dataclasses.replace(detour, target_box=(-1.0, 1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="target_box .* must lie inside the domain"):
        dataclasses.replace(params, target_box=(-4.0, 1.0, -1.0, 1.0))


def test_the_ppo_surrogate_of_single_samples_is_the_policy_gradient_at_ratio_one():
    params = _crossing(observation=("flow", "target"))
    cfg = config.fast(params)
    nets = cell_batch.networks_for(cfg)
    key = jax.random.key(0)
    obs = jax.random.normal(key, (32, params.observation_size))
    actor_params = nets.actor.init(key, obs[0])
    critic_params = nets.critic.init(jax.random.fold_in(key, 1), obs[0])
    actions = jax.random.randint(jax.random.fold_in(key, 2), (32,), 0, params.n_headings)
    log_probs = jax.nn.log_softmax(nets.actor.apply(actor_params, obs))
    taken = jnp.take_along_axis(log_probs, actions[:, None], -1)[:, 0]
    batch = sample_batch.SampleBatch(obs, actions, jnp.full(32, 1 / 32),
                                     jax.random.normal(jax.random.fold_in(key, 3), (32,)),
                                     jax.random.normal(jax.random.fold_in(key, 4), (32,)), taken)
    ppo = sample_batch.sample_gradients(nets, actor_params, critic_params, batch, cfg)
    a2c_cfg = config.replace(cfg, algorithm=apnjax.agents.A2C(entropy_coef=0.01,
                                                              critic_hidden=256))
    a2c = sample_batch.sample_gradients(nets, actor_params, critic_params,
                                        batch._replace(old_log_prob=None), a2c_cfg)
    for left, right in zip(jax.tree.leaves(ppo), jax.tree.leaves(a2c), strict=True):
        np.testing.assert_allclose(np.asarray(left), np.asarray(right), rtol=1e-4, atol=1e-7)


def test_training_on_local_senses_runs_and_its_greedy_path_is_an_environment_flight():
    # Random starts and targets over the whole domain in training; evaluation from the fixed
    # start to the fixed target.
    params = _crossing(observation=("flow", "target"), start_box=(0.0, 3.0, 0.0, 3.0),
                       target_box=(0.0, 3.0, 0.0, 3.0))
    cfg = config.fast(params, n_updates=4, curve_every=2, n_envs=16, n_steps=8)
    result = apnjax.train(cfg, seeds=2, progress=False)
    np.testing.assert_allclose(np.asarray(result.greedy.positions)[:, 0], [params.start] * 2)
    # Greedy flights from other starts; from the fixed start they are the training's own.
    starts = np.array([params.start, (1.5, 0.2), (2.9, 0.1)])
    away = evaluation.from_starts(result, starts)
    assert away.reached.shape == (2, 3) and away.reflown_time.shape == (2, 3)
    np.testing.assert_allclose(away.arrival_time[:, 0], np.asarray(result.arrival_time),
                               rtol=1e-6)
    with pytest.raises(ValueError, match=r"starts\[1\]"):
        evaluation.from_starts(result, [(0.1, 0.1), (5.0, 0.0)])
    # Flights to other targets; to the fixed one they are the flights above.
    goals = np.array([params.target, (0.5, 2.5), (1.5, 1.5)])
    elsewhere = evaluation.from_starts(result, starts, targets=goals)
    np.testing.assert_array_equal(elsewhere.targets, goals)
    np.testing.assert_allclose(elsewhere.arrival_time[:, 0], away.arrival_time[:, 0])
    greedy_there = apnjax.agents.networks.greedy_rollout(
        cell_batch.networks_for(cfg).actor, jax.tree.map(lambda x: x[1], result.params),
        params, start=starts[1], target=goals[1])
    np.testing.assert_allclose(elsewhere.arrival_time[1, 1], float(greedy_there.arrival_time),
                               rtol=1e-6)
    with pytest.raises(ValueError, match="must pair with starts"):
        evaluation.from_starts(result, starts, targets=goals[:2])
    with pytest.raises(ValueError, match="inside the target ball"):
        evaluation.from_starts(result, starts, targets=[starts[0], goals[1], goals[2]])
    assert np.all(np.isfinite(np.asarray(result.curves.mean_return)[:, -1])
                  | np.isnan(np.asarray(result.curves.mean_return)[:, -1]))
    # The greedy trajectory is what the environment flies for its actions.
    greedy = jax.tree.map(lambda x: x[0], result.greedy)
    replayed = env.replay(params, greedy.actions)
    np.testing.assert_allclose(np.asarray(replayed.positions), np.asarray(greedy.positions),
                               atol=1e-5)
    kernel = result.params["params"]["hidden_0"]["kernel"]
    assert kernel.shape == (2, params.observation_size, 250)


def test_gymnax_passes_the_senses_on():
    pytest.importorskip("gymnax")
    from apnjax.gymnax import GymnaxNavigation

    params = _crossing(observation=("flow", "target"))
    gymnax_env = GymnaxNavigation(params)
    space = gymnax_env.observation_space()
    assert space.shape == (4,)
    obs, _ = gymnax_env.reset(jax.random.key(0))
    assert obs.shape == (4,)
    with pytest.raises(ValueError, match="draws the cell"):
        GymnaxNavigation(params, observation="image")
