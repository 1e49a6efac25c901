"""optimal.cell_policy on the analytic flows: a cell policy built from exact optima, flown in the
environment (its look-ahead on other fields: test_sampled_data)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import apnjax
from apnjax import env, fields
from apnjax.optimal import cell_policy


def test_in_still_water_along_a_heading_of_the_set_it_takes_the_straight_line():
    params = env.EnvParams(field=fields.linear(0.0), domain=(-1.0, 6.0, -1.0, 1.0),
                           start=(0.0, 0.0), target=(5.0, 0.0), target_radius=0.1,
                           resolution=(14, 4), dt=0.1, max_steps=100)
    policy = cell_policy(params)
    assert policy.optimum == pytest.approx(4.9, abs=1e-9)
    assert policy.time == pytest.approx(4.9, rel=2e-5)  # the environment runs in float32
    assert np.all(policy.actions == 0) and policy.arrived


def test_on_linear_i_it_is_flyable_and_within_the_headings_error_of_the_optimum():
    params = apnjax.preset("linear-I").env
    policy = cell_policy(params)
    assert policy.arrived
    assert policy.optimum <= policy.time <= 1.005 * policy.optimum
    entered = policy.table >= 0
    assert np.all(policy.table[entered] < params.n_headings)
    # Every cell the flight entered has its heading, and the flight used only those.
    flight = env.replay(params, jnp.asarray(policy.actions), len(policy.actions))
    cells = np.asarray(env.cell_index(flight.positions[: len(policy.actions)], params))
    np.testing.assert_array_equal(np.flatnonzero(entered), np.unique(cells))
    np.testing.assert_array_equal(policy.table[cells], policy.actions)


def test_cell_policy_refuses_what_it_cannot_solve():
    params = apnjax.preset("linear-I").env
    with pytest.raises(TypeError, match="EnvParams"):
        cell_policy(apnjax.preset("linear-I"))
    with pytest.raises(ValueError, match="steady"):
        cell_policy(dataclasses.replace(params, field=fields.double_gyre()))
    with pytest.raises(ValueError, match="finite heading set"):
        cell_policy(dataclasses.replace(params, n_headings=None))
    with pytest.raises(ValueError, match="deterministic"):
        cell_policy(dataclasses.replace(params, rotational_diffusion=0.1))
    with pytest.raises(ValueError, match="refinement"):
        cell_policy(params, refinement=0)
    with pytest.raises(ValueError, match="optimum"):
        cell_policy(params, optimum=-1.0)
