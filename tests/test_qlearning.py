"""Tabular Q-learning: convergence to a closed-form Q on a tiny no-flow task, vmap, bad input."""

import dataclasses

import jax
import numpy as np
import pytest

from apnjax import env, fields
from apnjax.baselines import qlearning

DISCOUNT, REWARD_STEP, REWARD_GOAL = 0.9, -1.0, 0.5


def corridor() -> env.EnvParams:
    """A 4 x 2-cell corridor without flow: the target lies three steps straight ahead (+x).

    Steps are 0.5 long and the corridor 0.5 wide, so any sideways or backward first step
    leaves it; with 4 headings the only way to the target is heading 0 three times.
    """
    return env.EnvParams(
        field=fields.linear(0.0), domain=(-0.25, 1.75, -0.25, 0.25), start=(0.0, 0.0),
        target=(1.5, 0.0), target_radius=0.1, dt=0.5, reward_step=REWARD_STEP,
        reward_goal=REWARD_GOAL, resolution=(4, 2), n_headings=4, max_steps=10,
    )


@pytest.fixture(scope="module")
def trained():
    keys = jax.random.split(jax.random.key(0), 3)
    return qlearning.train(corridor(), keys, 20_000, discount=DISCOUNT)


def test_converges_to_the_closed_form_q_values(trained):
    params = corridor()
    # Along the optimal path V(s2) = R_t + R_G (arrival), V(s1) = R_t + g V(s2), ...
    last = REWARD_STEP + REWARD_GOAL
    middle = REWARD_STEP + DISCOUNT * last
    first = REWARD_STEP + DISCOUNT * middle
    cells = [int(env.cell_index(np.array(p), params)) for p in ((0, 0), (0.5, 0), (1.0, 0))]
    np.testing.assert_allclose(trained.q[:, cells, 0], [[first, middle, last]] * 3, atol=1e-3)
    # Stepping out of the corridor is terminal: R_t plus the boundary penalty.
    np.testing.assert_allclose(
        trained.q[:, cells[0], 1], REWARD_STEP + params.boundary_penalty, atol=1e-3
    )


def test_greedy_policy_goes_straight_to_the_target(trained):
    greedy = trained.greedy
    assert np.all(greedy.arrived)
    np.testing.assert_array_equal(greedy.length, 3)
    np.testing.assert_array_equal(greedy.actions[:, :3], 0)
    # Entry into the ball of radius 0.1 around x = 1.5 at unit speed.
    np.testing.assert_allclose(greedy.time, 1.4, rtol=1e-5)
    assert np.all(trained.arrivals > 0) and np.all(trained.arrivals <= trained.episodes)


def test_vmap_over_seeds_equals_a_loop_and_is_deterministic():
    params = dataclasses.replace(corridor(), field=fields.linear(0.3))
    keys = jax.random.split(jax.random.key(1), 2)
    batched = qlearning.train(params, keys, 300)
    train_one = jax.jit(qlearning.make_train(params, 300))
    for seed, key in enumerate(keys):
        single = train_one(key)
        np.testing.assert_allclose(batched.q[seed], single.q, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(batched.episodes[seed], single.episodes)
    again = qlearning.train(params, keys, 300)
    np.testing.assert_array_equal(again.q, batched.q)
    # Different seeds explore differently.
    assert not np.array_equal(batched.q[0], batched.q[1])


def test_si_environment_has_the_stated_rewards_and_square_cells():
    params = qlearning.si_shear_env()
    assert params.resolution == (19, 43) and params.n_headings == 60
    np.testing.assert_allclose(params.cell_size(), [0.05, 0.05], rtol=1e-6)
    np.testing.assert_allclose([params.dt, params.target_radius], [0.05, 0.05], rtol=1e-6)
    assert params.max_steps * params.dt == pytest.approx(10.0)
    assert params.reward_step == -1.0 and params.reward_goal == 0.5
    np.testing.assert_allclose(params.boundary_penalty, -100.0)
    np.testing.assert_allclose(params.field(np.array([0.0, 0.0])), [-0.8, 0.0])


def test_si_environment_runs_a_short_training():
    result = qlearning.train(qlearning.si_shear_env(), jax.random.split(jax.random.key(0), 2),
                             500)
    assert result.q.shape == (2, 19 * 43, 60)
    assert result.greedy.positions.shape == (2, 201, 2)
    assert np.all(np.isfinite(result.q)) and np.all(result.q <= 0.5)


@pytest.mark.parametrize(
    ("options", "error", "message"),
    [
        ({"n_steps": 0}, ValueError, "n_steps"),
        ({"n_steps": 1.5}, TypeError, "n_steps"),
        ({"learning_rate": 0.0}, ValueError, "learning_rate"),
        ({"epsilon": 1.5}, ValueError, "epsilon"),
        ({"epsilon_final": -0.1}, ValueError, "epsilon_final"),
        ({"discount": float("nan")}, ValueError, "discount"),
    ],
)
def test_bad_input_raises_naming_the_parameter(options, error, message):
    arguments = {"n_steps": 10} | options
    with pytest.raises(error, match=message):
        qlearning.make_train(corridor(), **arguments)


def test_bad_params_and_keys():
    with pytest.raises(TypeError, match="params"):
        qlearning.make_train({"dt": 0.1}, 10)
    with pytest.raises(ValueError, match="keys"):
        qlearning.train(corridor(), jax.random.key(0), 10)
