import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import fields, optimal
from apnjax.env import EnvParams
from apnjax.optimal import markov_chain as st

# A corridor without flow: the target straight ahead along the heading psi = 0.
CORRIDOR = dict(domain=(0.0, 1.6, 0.0, 1.0), start=(0.3, 0.5), target=(1.3, 0.5))


def _corridor(grid=(65, 41), **changes):
    return st.stochastic(fields.linear(0.0), **CORRIDOR, radius=0.1, grid=grid, **changes)


def test_without_noise_the_straight_heading_takes_distance_minus_radius():
    solution = _corridor()
    assert solution.converged
    assert solution.time == pytest.approx(0.9, abs=1e-4)
    start_node = (np.abs(solution.x - 0.3).argmin(), np.abs(solution.y - 0.5).argmin())
    assert solution.actions[start_node] == 0 and solution.policy[start_node] == 0.0


def test_without_noise_a_linear_flow_is_within_one_percent_of_the_exact_optimum():
    field, start, target = fields.linear(0.3), (0.0, 0.0), (1.0, 1.0)
    exact = optimal.exact(field, start, target, radius=0.05).time
    solution = st.stochastic(field, (-0.15, 1.15, -0.15, 1.15), start, target, radius=0.05,
                             grid=81)
    assert exact <= solution.time <= 1.01 * exact


def test_more_noise_costs_more_expected_time():
    times = [_corridor(translational_diffusion=d).time for d in (0.0, 0.005, 0.02)]
    assert times[0] < times[1] < times[2]


def test_its_policy_flown_in_the_noisy_environment_takes_the_time_it_predicts():
    d_t = 0.005
    solution = _corridor(translational_diffusion=d_t)
    # The grid's own error, measured against a grid twice as fine.
    finer = _corridor(grid=(129, 81), translational_diffusion=d_t)
    params = EnvParams(field=fields.linear(0.0), **CORRIDOR, target_radius=0.1, dt=0.1,
                       resolution=(16, 10), max_steps=60, translational_diffusion=d_t)
    flights = st.fly(solution, params, episodes=2000)
    assert not flights.left.any() and np.isfinite(flights.arrival_time).all()
    cost = flights.cost(exit_time=None)
    sampling = cost.std() / np.sqrt(cost.size)
    assert abs(cost.mean() - solution.time) < 3 * sampling + abs(finer.time - solution.time)
    assert solution.time > 0.9  # the noise costs something: it is not the deterministic time


def test_rotational_effects_match_a_sampled_orientation():
    v0, d_r, dt = 1.0, 2.0, 0.1
    speed, diffusion = st.rotational_effects(v0, d_r, dt)
    rng = np.random.default_rng(0)
    steps = 200
    theta = np.cumsum(rng.normal(0.0, np.sqrt(2 * d_r * dt / steps), (50_000, steps)), axis=1)
    displacement = v0 * dt / steps * np.stack([np.cos(theta).sum(1), np.sin(theta).sum(1)], 1)
    assert speed * dt == pytest.approx(displacement[:, 0].mean(), rel=0.01)
    spread = displacement.var(axis=0).sum() / (4 * dt)
    assert diffusion == pytest.approx(spread, rel=0.05)
    assert st.rotational_effects(v0, 0.0, dt) == (v0, 0.0)


def test_exits_cost_their_time_and_walls_do_not():
    # From next to the wall with strong noise, an exit is likely unless the walls hold.
    near_wall = dict(CORRIDOR, start=(0.3, 0.08))
    walls = st.stochastic(fields.linear(0.0), **near_wall, radius=0.1, grid=(65, 41),
                          translational_diffusion=0.05)
    exits = st.stochastic(fields.linear(0.0), **near_wall, radius=0.1, grid=(65, 41),
                          translational_diffusion=0.05, exit_time=50.0)
    assert exits.time > walls.time


@pytest.mark.parametrize(
    ("changes", "error", "message"),
    [
        ({"translational_diffusion": -0.1}, ValueError, "translational_diffusion"),
        ({"rotational_diffusion": float("nan")}, ValueError, "rotational_diffusion"),
        ({"grid": 20}, ValueError, "too coarse for the ball"),
        ({"exit_time": 0.0}, ValueError, "exit_time"),
        ({"decision_interval": -1.0}, ValueError, "decision_interval"),
        ({"n_headings": 1}, ValueError, "n_headings"),
    ],
)
def test_bad_input_is_named_before_anything_runs(changes, error, message):
    with pytest.raises(error, match=message):
        _corridor(**changes)


def test_a_field_that_is_not_finite_on_the_grid_is_refused():
    field = fields.from_callable(lambda r: jnp.where(r[0] > 1.0, jnp.nan, 0.0) * r)
    with pytest.raises(ValueError, match="NaN or inf"):
        st.stochastic(field, **CORRIDOR, radius=0.1, grid=(65, 41))


def test_fly_checks_its_inputs():
    solution = _corridor()
    params = EnvParams(field=fields.linear(0.0), **CORRIDOR, target_radius=0.1, dt=0.1,
                       resolution=(16, 10), max_steps=20, n_headings=8)
    with pytest.raises(ValueError, match="n_headings"):
        st.fly(solution, params)
    with pytest.raises(ValueError, match="episodes"):
        st.fly(solution, dataclasses.replace(params, n_headings=60), episodes=0)


def test_fly_policy_flies_any_feedback_the_way_the_environment_does():
    params = EnvParams(field=fields.linear(0.0), **CORRIDOR, target_radius=0.1, dt=0.1,
                       resolution=(16, 10), max_steps=30)
    straight = st.fly_policy(lambda position: jnp.int32(0), params, episodes=3)
    np.testing.assert_allclose(straight.arrival_time, 0.9, atol=1e-5)
    backwards = st.fly_policy(lambda position: jnp.int32(30), params, episodes=2)
    assert backwards.left.all() and np.isinf(backwards.arrival_time).all()
    np.testing.assert_allclose(backwards.cost(exit_time=5.0), 0.3 + 5.0, atol=1e-5)
    assert np.isinf(backwards.cost(exit_time=None)).all()
