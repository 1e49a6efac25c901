"""optimal.step_policy (the sampled-data optimum) and cell_policy's look-ahead on fields
without an exact optimum."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

import apnjax
from apnjax import env, fields
from apnjax.optimal import cell_policy, markov_chain, step_policy


def _uniform_flow_env(u, dt=0.1):
    x = np.linspace(-1.0, 6.0, 36)
    y = np.linspace(-2.0, 4.0, 31)
    field = fields.from_grid(np.full((36, 31), u[0]), np.full((36, 31), u[1]), x, y)
    return env.EnvParams(field=field, domain=(-1.0, 6.0, -2.0, 4.0), start=(0.0, 0.0),
                         target=(5.0, 2.0), target_radius=0.2, resolution=(14, 12), dt=dt,
                         max_steps=200)


def _uniform_flow_optimum(params, u):
    """The straight-line optimum: the smallest T with |d - u T| = v0 T + r."""
    d = np.subtract(params.target, params.start)
    u, v0, r = np.asarray(u, float), params.v0, params.target_radius
    a, b, c = u @ u - v0**2, -2.0 * (d @ u + v0 * r), d @ d - r**2
    roots = np.roots([a, b, c])
    return float(min(t.real for t in roots if abs(t.imag) < 1e-12 and t.real > 0))


def test_still_water_along_a_heading_of_the_set_is_the_straight_line():
    params = dataclasses.replace(_uniform_flow_env((0.0, 0.0)), target=(5.0, 0.0))
    policy = step_policy(params, spacing=0.1)
    assert policy.arrived and policy.converged
    assert policy.time == pytest.approx(4.8, rel=2e-5)  # float32 environment
    # Straight along heading 0; the last, partial step may enter the ball as fast another way.
    assert np.all(policy.actions[:-1] == 0)
    assert policy.claimed == pytest.approx(4.8, rel=0.02)  # the grid's estimate


@pytest.mark.parametrize("u", [(0.4, 0.0), (-0.3, 0.5)])
def test_in_a_uniform_flow_the_flight_is_within_the_headings_error_and_never_faster(u):
    params = _uniform_flow_env(u)
    optimum = _uniform_flow_optimum(params, u)
    policy = step_policy(params, spacing=0.1)
    assert policy.arrived
    # A flown time cannot beat the optimum; 60 headings and a grid cost it at most 1%.
    assert optimum * (1 - 1e-5) <= policy.time <= 1.01 * optimum
    assert policy.values.shape == (len(policy.x), len(policy.y))
    assert np.all(policy.values[np.isfinite(policy.values)] >= 0)


def test_value_iteration_from_below_and_from_above_meets_at_one_fixed_point():
    # step_policy iterates from above, stochastic from 0: the same chain must give the same
    # time-to-go wherever the target is reached (a leaving step costs exit_time either way).
    params = _uniform_flow_env((0.4, 0.0), dt=0.2)
    x, y = np.linspace(-1.0, 6.0, 29), np.linspace(-2.0, 4.0, 25)
    solve = dict(exit_time=50.0, max_time=50.0, tolerance=1e-6, max_iterations=5000)
    below = markov_chain.node_values(params, x, y, **solve)
    above = markov_chain.node_values(params, x, y, from_above=True, **solve)
    assert below.change <= 1e-6 and above.change <= 1e-6
    reached = np.isfinite(below.values)
    np.testing.assert_array_equal(reached, np.isfinite(above.values))
    assert reached.mean() > 0.5
    np.testing.assert_allclose(below.values[reached], above.values[reached], atol=1e-4)


def test_cell_policy_looks_ahead_where_no_exact_optimum_exists():
    u = (0.4, 0.0)
    params = _uniform_flow_env(u)
    optimum = _uniform_flow_optimum(params, u)
    policy = cell_policy(params, spacing=0.1, optimum=optimum)
    assert policy.method == "look-ahead" and policy.arrived
    assert policy.optimum == optimum
    assert optimum * (1 - 1e-5) <= policy.time <= 1.01 * optimum
    # It is a cell policy: every step took its cell's heading.
    flight = env.replay(params, jnp.asarray(policy.actions), len(policy.actions))
    cells = np.asarray(env.cell_index(flight.positions[: len(policy.actions)], params))
    np.testing.assert_array_equal(policy.table[cells], policy.actions)
    assert policy.step_optimum.time >= optimum * (1 - 1e-5)


def test_a_walled_in_target_gives_no_policy_and_no_finite_time():
    # A flow of 2 v0 towards -x everywhere: the target upstream cannot be reached.
    params = _uniform_flow_env((-2.0, 0.0))
    policy = step_policy(params, spacing=0.2)
    assert not policy.arrived and math.isinf(policy.time)
    looked = cell_policy(params, spacing=0.2, optimum=1.0, max_backtracks=5)
    assert not looked.arrived and math.isinf(looked.time) and len(looked.actions) == 0


def test_bad_input_is_refused_before_anything_runs():
    params = _uniform_flow_env((0.4, 0.0))
    with pytest.raises(ValueError, match="spacing"):
        step_policy(params, spacing=0.0)
    with pytest.raises(ValueError, match="finite heading set"):
        step_policy(dataclasses.replace(params, n_headings=None))
    with pytest.raises(ValueError, match="deterministic"):
        step_policy(dataclasses.replace(params, translational_diffusion=0.1))
    with pytest.raises(ValueError, match="steady"):
        step_policy(dataclasses.replace(params, field=fields.double_gyre()))
    with pytest.raises(ValueError, match="max_backtracks"):
        cell_policy(params, max_backtracks=-1)
    with pytest.raises(TypeError, match="EnvParams"):
        step_policy(apnjax.preset("linear-I"))


@pytest.mark.slow
def test_on_grf4_i_no_policy_that_holds_a_heading_per_step_beats_the_certified_optimum():
    params = apnjax.preset("grf4-I").env
    policy = cell_policy(params)
    assert policy.arrived and policy.step_optimum.arrived
    # Flown times: neither beats the certified optimum.
    assert policy.optimum <= policy.step_optimum.time <= 1.1 * policy.optimum
    assert policy.optimum <= policy.time <= 1.1 * policy.optimum


def test_an_obstacle_on_the_straight_line_is_flown_around():
    from apnjax import obstacles

    still = dataclasses.replace(_uniform_flow_env((0.0, 0.0)), target=(5.0, 0.0))
    wall = obstacles.box((2.0, -1.0), (2.4, 1.0))
    params = dataclasses.replace(still, obstacles=(wall,))
    policy = step_policy(params, spacing=0.1)
    assert policy.arrived and np.isfinite(policy.time)
    # The shortest way round: to the corner (2, 1), along the wall's top, on to the ball
    # (5.22, where the straight line ignoring the wall takes 4.8).
    around = math.hypot(2.0, 1.0) + 0.4 + math.hypot(2.6, 1.0) - 0.2
    assert around * (1 - 1e-4) <= policy.time <= 1.05 * around
    flight = env.replay(params, jnp.asarray(policy.actions), len(policy.actions))
    assert not bool(flight.left_domain)
