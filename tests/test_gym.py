import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from test_env import make_params  # noqa: E402

from apnjax import env  # noqa: E402
from apnjax.gym import NavigationEnv, env_id  # noqa: E402
from apnjax.presets import PRESETS, preset  # noqa: E402


def straight_line_params(**overrides):
    """No flow, target 2.03 to the right of the start: heading 0 arrives within step 20."""
    return make_params(**{"resolution": (40, 30), **overrides})


def gym_episode(gym_env, cell_policy, seed=0):
    """Steps ``gym_env`` with action ``cell_policy[cell]`` to the end of an episode."""
    obs, _ = gym_env.reset(seed=seed)
    cell = obs if gym_env.observation == "cell" else int(np.argmax(obs))
    records = []
    while True:
        obs, reward, terminated, truncated, info = gym_env.step(int(cell_policy[cell]))
        cell = obs if gym_env.observation == "cell" else int(np.argmax(obs))
        records.append((int(cell), reward, terminated, truncated, info))
        if terminated or truncated:
            return records


@pytest.mark.parametrize("observation", ["cell", "image", "one_hot"])
def test_gymnasium_env_checker_passes(observation):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings
        check_env(NavigationEnv.from_preset("linear-I", observation=observation),
                  skip_render_check=True)


def test_spaces_match_the_environment():
    params = preset("shear-I").env
    cell_env = NavigationEnv(params)
    image_env = NavigationEnv(params, observation="image")
    flat_env = NavigationEnv(params, observation="one_hot")
    assert cell_env.action_space == gymnasium.spaces.Discrete(params.n_headings)
    assert cell_env.observation_space == gymnasium.spaces.Discrete(params.n_cells)
    assert image_env.observation_space.shape == params.resolution
    assert flat_env.observation_space.shape == (params.n_cells,)
    assert image_env.observation_space.dtype == flat_env.observation_space.dtype == np.float32


def test_image_observations_are_the_papers_one_hot_image():
    params = preset("shear-I").env  # non-square grid: catches a transposed image
    cell_env = NavigationEnv(params)
    image_env = NavigationEnv(params, observation="image")
    flat_env = NavigationEnv(params, observation="one_hot")
    cell, _ = cell_env.reset(seed=1)
    image, _ = image_env.reset(seed=1)
    flat, _ = flat_env.reset(seed=1)
    for action in (5, 5, 17, 17, 40):
        want = np.asarray(env.one_hot_image(cell, params))
        np.testing.assert_array_equal(image, want)
        np.testing.assert_array_equal(flat, want.ravel())
        assert image in image_env.observation_space and flat in flat_env.observation_space
        cell, image, flat = (e.step(action)[0] for e in (cell_env, image_env, flat_env))


@pytest.mark.parametrize(
    "case, params, action",
    [
        ("arrives", straight_line_params(), 0),
        ("leaves the domain", straight_line_params(), 30),
        ("truncates", straight_line_params(max_steps=7), 0),
    ],
)
def test_episode_ends_like_the_pure_env(case, params, action):
    records = gym_episode(NavigationEnv(params), np.full(params.n_cells, action))
    trajectory = env.rollout(jax.random.key(0), params, lambda key, obs: jnp.int32(action))
    *_, terminated, truncated, info = records[-1]
    assert len(records) == int(trajectory.length)
    assert info["arrived"] == bool(trajectory.arrived) == (case == "arrives")
    assert info["left_domain"] == bool(trajectory.left_domain) == (case == "leaves the domain")
    assert terminated == (case != "truncates")
    assert truncated == (case == "truncates")
    assert not any(r[2] or r[3] for r in records[:-1])
    if case == "arrives":
        np.testing.assert_allclose(info["arrival_time"], trajectory.time, rtol=1e-6)
    else:
        assert info["arrival_time"] == np.inf


def towards_target_policy(params, seed):
    """A random cell policy within 60 degrees of the start-to-target heading: long episodes."""
    dx, dy = np.subtract(params.target, params.start)
    centre = round(np.arctan2(dy, dx) / (2 * np.pi) * params.n_headings)
    spread = params.n_headings // 6
    offsets = np.random.default_rng(seed).integers(-spread, spread + 1, params.n_cells)
    return (centre + offsets) % params.n_headings


# Smooth fields only: the adapter compiles the step with the parameters as constants, so it
# agrees with env.step to float rounding, and a rough GRF force amplifies rounding ~100x a step.
@pytest.mark.parametrize("name", ["linear-I", "shear-I"])
@pytest.mark.parametrize("observation", ["cell", "image"])
def test_cell_policy_trajectory_equals_rollout(name, observation):
    params = preset(name).env
    cell_policy = towards_target_policy(params, seed=3)
    records = gym_episode(NavigationEnv(params, observation=observation), cell_policy)
    table = jnp.asarray(cell_policy, dtype=jnp.int32)
    trajectory = jax.jit(env.rollout, static_argnums=2)(
        jax.random.key(0), params, lambda key, obs: table[obs]
    )
    length = int(trajectory.length)
    assert len(records) == length > 5
    positions = np.stack([r[4]["position"] for r in records])
    np.testing.assert_allclose(positions, trajectory.positions[1 : length + 1], atol=1e-5)
    np.testing.assert_allclose([r[1] for r in records], trajectory.rewards[:length], rtol=1e-6)
    np.testing.assert_array_equal(
        [r[0] for r in records], env.cell_index(trajectory.positions[1 : length + 1], params)
    )
    np.testing.assert_allclose(records[-1][4]["time"], trajectory.time, rtol=1e-6)
    assert [r[4]["step"] for r in records] == list(range(1, length + 1))


def test_fixed_action_sequence_equals_direct_steps():
    params = preset("linear-I").env
    actions = np.random.default_rng(7).integers(0, params.n_headings, 40)
    gym_env = NavigationEnv(params)
    gym_env.reset(seed=0)
    _, state = env.reset(jax.random.key(0), params)
    direct_step = jax.jit(env.step)
    for action in actions:
        obs, reward, terminated, truncated, info = gym_env.step(int(action))
        cell, state, want_reward, want_terminated, want_truncated, want_info = direct_step(
            jax.random.key(0), state, jnp.int32(action), params
        )
        assert obs == int(cell)
        np.testing.assert_allclose(reward, want_reward, rtol=1e-6)
        np.testing.assert_allclose(info["position"], state.position, atol=1e-6)
        assert (terminated, truncated) == (bool(want_terminated), bool(want_truncated))
        assert info["left_domain"] == bool(want_info["left_domain"])
        if terminated or truncated:
            break


def test_registered_presets_make_the_preset_env():
    for name in PRESETS:
        made = gymnasium.make(env_id(name), observation="image").unwrapped
        assert isinstance(made, NavigationEnv)
        assert made.params.resolution == preset(name).env.resolution
        np.testing.assert_array_equal(made.params.start, preset(name).env.start)
        assert made.observation == "image"


def test_reset_restarts_the_episode():
    params = dataclasses.replace(preset("linear-I").env, max_steps=3)
    gym_env = NavigationEnv(params)
    first, _ = gym_env.reset(seed=0)
    for _ in range(3):
        gym_env.step(8)
    again, info = gym_env.reset()
    assert again == first == int(env.cell_index(jnp.asarray(params.start), params))
    assert info["step"] == 0 and info["time"] == 0.0
    assert gym_env.step(8)[4]["step"] == 1


def test_bad_input_is_rejected():
    params = preset("linear-I").env
    with pytest.raises(ValueError, match="observation"):
        NavigationEnv(params, observation="rgb")
    with pytest.raises(TypeError, match="params"):
        NavigationEnv("linear-I")
    with pytest.raises(ValueError, match="preset"):
        NavigationEnv.from_preset("linear-III")
    gym_env = NavigationEnv(params)
    with pytest.raises(RuntimeError, match="reset"):
        gym_env.step(0)
    gym_env.reset(seed=0)
    for action in (params.n_headings, -1, 1.5):
        with pytest.raises(ValueError, match="action"):
            gym_env.step(action)
