"""The environment resolves the field it is given: gridded fields get enough substeps.

A flight through a rough force (the GRF presets vary on a 0.02 node spacing) must be the
flight of the true system: the same actions flown 64x more finely end at the same place and
arrive at the same time.
"""

import dataclasses
import warnings

import jax
import numpy as np
import pytest

import apnjax
from apnjax import dynamics, env, fields


@pytest.mark.parametrize("name", ["grf4-I", "grf2-I"])
def test_random_actions_end_where_a_64x_finer_flight_ends(name):
    params = apnjax.preset(name).env
    error = env.integration_error(params, sequences=4, refinement=64)
    assert error.outcome_agrees.all()
    assert error.end_distance.max() < 0.01, error.end_distance


@pytest.mark.parametrize("name", ["grf4-I", "grf2-I"])
def test_arrival_time_agrees_with_a_64x_finer_flight(name):
    # A target put on the path of a random sequence, so that both flights arrive.
    base = apnjax.preset(name).env
    rng = np.random.default_rng(3)
    actions = (rng.integers(0, base.n_headings) + np.cumsum(rng.integers(-2, 3, 200))) % 60
    fine = dataclasses.replace(base, substeps=64 * base.substeps)
    path = np.asarray(env.replay(fine, actions).positions)
    inside = np.flatnonzero((path > 0.5).all(axis=1) & (path < 9.5).all(axis=1))
    waypoint = path[inside[len(inside) // 2]] + 0.05
    arrivals = []
    for params in (base, fine):
        params = dataclasses.replace(params, target=tuple(waypoint), target_radius=0.1)
        arrivals.append(env.replay(params, actions))
    assert all(bool(t.arrived) for t in arrivals)
    coarse, reference = (float(t.time) for t in arrivals)
    assert coarse == pytest.approx(reference, rel=1e-3)


def test_one_substep_on_a_rough_field_warns_and_is_far_off():
    params = apnjax.preset("grf4-I").env
    with pytest.warns(env.UnresolvedFieldWarning, match="substeps=1 does not resolve"):
        coarse = dataclasses.replace(params, substeps=1)
    assert env.integration_error(coarse, sequences=4).end_distance.max() > 0.1


def test_substeps_are_chosen_from_the_field():
    grf = apnjax.preset("grf4-I").env
    scale = grf.field.resolution()
    assert scale.spacing == pytest.approx(0.02)
    moved = float(grf.dt) / grf.substeps * (1.0 + scale.max_speed) / scale.spacing
    assert moved <= dynamics.NODES_PER_SUBSTEP < moved * grf.substeps / (grf.substeps - 1)
    assert apnjax.preset("linear-I").env.substeps == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert apnjax.preset("grf2-II").env.substeps > 1  # chosen, never warned about


def test_substeps_follow_the_field_strength_in_a_sweep():
    cfg = apnjax.config.fast(apnjax.preset("grf4-I"))
    stronger = apnjax.config.replace(cfg, k=3.0)
    assert stronger.env.substeps > cfg.env.substeps


def test_automatic_substeps_need_a_concrete_field():
    params = apnjax.preset("grf4-I").env

    def make(values):
        field = dataclasses.replace(params.field, values=values)
        return dataclasses.replace(params, field=field, substeps=None).substeps

    with pytest.raises(ValueError, match="substeps=None"):
        jax.jit(make)(params.field.values)


def test_analytic_and_callable_fields_need_one_substep():
    assert dynamics.resolving_substeps(fields.shear(-0.8), 0.025, 1.0) == 1
    swirl = fields.from_callable(lambda r: np.float32(0.1) * r[::-1])
    assert dynamics.resolving_substeps(swirl, 0.1, 1.0) == 1


def test_replaying_a_rollout_gives_the_rollout():
    params = apnjax.preset("grf4-I").env
    rollout = env.rollout(jax.random.key(1), params,
                          lambda key, obs: jax.random.randint(key, (), 0, 60))
    again = env.replay(params, rollout.actions, rollout.length)
    for name in ("positions", "actions", "rewards", "live", "length", "arrived", "time"):
        np.testing.assert_array_equal(getattr(again, name), getattr(rollout, name))


def test_replay_stops_after_length_and_checks_its_input():
    params = apnjax.preset("linear-I").env
    short = env.replay(params, np.full(10, 12), length=4)
    assert int(short.length) == 4 and not bool(short.arrived)
    with pytest.raises(ValueError, match="at most max_steps"):
        env.replay(params, np.zeros(params.max_steps + 1, int))
