"""The optimality gap on hand-made paths."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import env, fields
from apnjax.optimal import exact, optimality_gap

STRAIGHT = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])


def test_parallel_path_is_at_its_offset():
    shifted = STRAIGHT + [0.0, 0.3]
    gap = optimality_gap((2.5, shifted), (2.0, STRAIGHT))
    assert gap.relative_time_gap == pytest.approx(0.25)
    assert gap.time == 2.5 and gap.reference_time == 2.0
    assert gap.mean_distance == pytest.approx(0.3)
    assert gap.max_distance == pytest.approx(0.3)


def test_identical_path_has_no_gap():
    gap = optimality_gap((2.0, STRAIGHT), (2.0, STRAIGHT[::2]))  # fewer vertices, same line
    assert gap.relative_time_gap == 0.0
    assert gap.mean_distance == pytest.approx(0.0, abs=1e-12)
    assert gap.max_distance == pytest.approx(0.0, abs=1e-12)


def test_detour_distances_follow_arc_length():
    # A tent over the reference: up at 45 degrees to height 1 and back down. Along its arc
    # length the height grows linearly, so the mean distance is 1/2 and the max 1.
    tent = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    gap = optimality_gap((3.0, tent), (2.0, STRAIGHT))
    assert gap.mean_distance == pytest.approx(0.5, abs=1e-3)
    assert gap.max_distance == pytest.approx(1.0, abs=1e-3)
    assert gap.relative_time_gap == pytest.approx(0.5)


def test_distance_is_to_the_segments_not_the_vertices():
    sparse = np.array([[0.0, 0.0], [10.0, 0.0]])
    below = np.array([[5.0, -0.2], [6.0, -0.2]])
    gap = optimality_gap((1.0, below), (1.0, sparse))
    assert gap.max_distance == pytest.approx(0.2)


def test_path_that_did_not_arrive_has_an_infinite_gap():
    gap = optimality_gap((math.inf, STRAIGHT[:2]), (2.0, STRAIGHT))
    assert gap.relative_time_gap == math.inf
    assert gap.max_distance == pytest.approx(0.0)


def straight_episode_params(field, max_steps):
    """From (0, 0) to the ball of radius 0.1 around (2, 0), steps of dt = 0.5."""
    return env.EnvParams(field=field, domain=(-1.0, 3.0, -1.0, 1.0), start=(0.0, 0.0),
                         target=(2.0, 0.0), target_radius=0.1, dt=0.5, resolution=(8, 4),
                         max_steps=max_steps)


def test_results_and_trajectories_are_accepted():
    field = fields.linear(0.0)
    reference = exact(field, (0.0, 0.0), (2.0, 0.0), radius=0.1)
    assert optimality_gap(reference, reference).relative_time_gap == 0.0
    # An episode flown straight at the target with dt = 0.5 arrives at the optimum.
    params = straight_episode_params(field, max_steps=10)
    trajectory = env.rollout(jax.random.key(0), params, lambda key, obs: jnp.int32(0))
    gap = optimality_gap(trajectory, reference)
    assert gap.relative_time_gap == pytest.approx(0.0, abs=1e-5)
    assert gap.max_distance == pytest.approx(0.0, abs=1e-5)


def test_unarrived_trajectory_counts_as_infinite():
    field = fields.linear(0.0)
    params = straight_episode_params(field, max_steps=2)
    trajectory = env.rollout(jax.random.key(0), params, lambda key, obs: jnp.int32(0))
    reference = exact(field, (0.0, 0.0), (2.0, 0.0), radius=0.1)
    assert optimality_gap(trajectory, reference).relative_time_gap == math.inf


def test_bad_input():
    with pytest.raises(TypeError, match="path_or_result"):
        optimality_gap(STRAIGHT, (2.0, STRAIGHT))
    with pytest.raises(ValueError, match="shape"):
        optimality_gap((1.0, STRAIGHT[:, :1]), (2.0, STRAIGHT))
    with pytest.raises(ValueError, match="finite"):
        optimality_gap((1.0, STRAIGHT + [math.nan, 0.0]), (2.0, STRAIGHT))
    with pytest.raises(ValueError, match="time"):
        optimality_gap((-1.0, STRAIGHT), (2.0, STRAIGHT))
    unreachable = exact(fields.linear(0.5), (3.0, 0.0), (1.0, 2.0))
    with pytest.raises(ValueError, match="reference"):
        optimality_gap((1.0, STRAIGHT), unreachable)


def test_the_whole_step_floor_counts_the_optimums_steps():
    from apnjax.optimal.gap import whole_step_floor

    assert whole_step_floor(4.9405, 0.1) == pytest.approx(5.0 / 4.9405 - 1.0)
    # An optimum of exactly five steps leaves no floor (not six by rounding).
    assert whole_step_floor(0.5, 0.1) == pytest.approx(0.0, abs=1e-12)
