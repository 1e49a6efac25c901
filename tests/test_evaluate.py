
import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train import OPTIMAL_TIME, SMALL, TINY, _fast, _paper

from apnjax import config, evaluation, training
from apnjax.agents import cell_batch, networks, policy_head

CFG = _fast()


def _policy_heading(action, seed=0):
    """Actor variables whose greedy action is ``action`` in every cell (by the output bias)."""
    nets = cell_batch.networks_for(CFG)
    variables = nets.actor.init(jax.random.key(seed), jnp.int32(0))
    params = dict(variables["params"])
    params["logits"] = {**params["logits"], "bias": jnp.zeros(8).at[action].set(50.0)}
    return {"params": params}


# The diagonal path from the start into the target ball, and where it enters it.
START = np.array(SMALL.start)
ENTRY = START + OPTIMAL_TIME * np.array([1.0, 1.0]) / np.sqrt(2)


def test_greedy_diagonal_policy_is_optimal_with_zero_gap_and_distance():
    evaluation_result = evaluation.evaluate(_policy_heading(1), CFG,
                                            reference=(OPTIMAL_TIME, np.stack([START, ENTRY])))
    assert bool(evaluation_result.reached) and int(evaluation_result.steps) == 5
    assert float(evaluation_result.arrival_time) == pytest.approx(OPTIMAL_TIME, abs=1e-5)
    assert abs(float(evaluation_result.relative_time_gap)) < 1e-4
    assert float(evaluation_result.max_distance) < 1e-5
    np.testing.assert_allclose(evaluation_result.path[5], ENTRY, atol=1e-5)


def test_distance_to_a_parallel_reference_is_its_offset():
    offset = 0.03
    normal = np.array([1.0, -1.0]) / np.sqrt(2)
    reference = (OPTIMAL_TIME * 1.1, np.stack([START, ENTRY]) + offset * normal)
    result = evaluation.evaluate(_policy_heading(1), CFG, reference=reference)
    assert float(result.mean_distance) == pytest.approx(offset, rel=1e-4)
    assert float(result.max_distance) == pytest.approx(offset, rel=1e-4)
    assert float(result.relative_time_gap) == pytest.approx(1 / 1.1 - 1, rel=1e-4)


def test_batches_of_parameters_and_paths_that_miss():
    # Heading 5 (225 deg) runs into the lower-left wall: no arrival, infinite gap.
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), _policy_heading(1), _policy_heading(5))
    result = evaluation.evaluate(stacked, CFG, reference=(OPTIMAL_TIME, np.stack([START, ENTRY])))
    np.testing.assert_array_equal(result.reached, [True, False])
    np.testing.assert_array_equal(result.left_domain, [False, True])
    assert np.isinf(result.arrival_time[1]) and np.isinf(result.relative_time_gap[1])
    assert result.path.shape == (2, SMALL.max_steps + 1, 2)
    no_reference = evaluation.evaluate(stacked, CFG)
    assert np.all(np.isnan(no_reference.mean_distance))


def test_evaluating_a_training_result_repeats_its_greedy_paths():
    assert CFG.greedy == "mean"  # the fast recipe's, in a deterministic environment
    result = training.train(config.replace(CFG, greedy="mode"), seeds=2, progress=False)
    again = evaluation.evaluate(result)
    np.testing.assert_array_equal(again.path, result.greedy.positions)
    np.testing.assert_array_equal(again.arrival_time, result.arrival_time)
    np.testing.assert_array_equal(again.steps, result.greedy.length)
    assert networks.table(result.params).shape[0] == 2
    # The greedy rule changes what a run judges, not what it learns.
    by_mean = training.train(CFG, seeds=2, progress=False)
    chex.assert_trees_all_equal(by_mean.params, result.params)
    np.testing.assert_array_equal(evaluation.evaluate(by_mean).path, by_mean.greedy.positions)
    np.testing.assert_array_equal(evaluation.evaluate(by_mean, greedy="mode").path,
                                  result.greedy.positions)
    kept = evaluation.evaluate(by_mean, policy="best").arrival_time
    np.testing.assert_allclose(kept, np.min(by_mean.curves.greedy_time, axis=1))


def test_the_greedy_rule_does_not_change_what_the_paper_recipe_learns():
    by_mean = training.train(_paper(), seeds=2, progress=False)
    assert by_mean.config.greedy == "mean"  # the paper recipe's read-out (inferred, measured)
    by_mode = training.train(_paper(greedy="mode"), seeds=2, progress=False)
    chex.assert_trees_all_equal(by_mean.params, by_mode.params)
    np.testing.assert_array_equal(evaluation.evaluate(by_mean, greedy="mode").path,
                                  by_mode.greedy.positions)
    np.testing.assert_array_equal(evaluation.evaluate(by_mean).path, by_mean.greedy.positions)


def test_bare_parameters_need_a_config():
    with pytest.raises(ValueError, match="config="):
        evaluation.evaluate(_policy_heading(1))


def test_summarize_finds_the_first_point_that_meets_the_goal():
    inf = np.inf
    times = np.array([[inf, 5.2, 5.0], [inf, 5.1, 5.02], [inf, inf, 5.05], [5.3, 5.05, inf]])
    per_seed = np.ones((4, 1))
    curves = training.Curves(
        update=per_seed * [10, 20, 30], episodes=per_seed * [50, 90, 130],
        agent_steps=per_seed * [100, 200, 300], mean_return=per_seed * 0,
        mean_length=per_seed * 0, success_rate=per_seed * 0, live_fraction=per_seed * 0,
        greedy_reached=np.isfinite(times), greedy_time=times,
    )
    state = training.RunnerState(None, None, None, None, None, None,
                                 agent_steps=np.full(4, 300), simulated_steps=np.full(4, 400))
    result = training.TrainResult(None, state, curves, None, np.array([5.0, 6.0, 7.0]))
    # With 3/4 of the seeds and a 2% tolerance around 4.94 (5.0388): point 1 has the seeds but
    # a median of 5.15; point 2 has a median of 5.035.
    summary = evaluation.summarize(result, reference_time=4.94, fraction=0.75, tolerance=0.02)
    assert (summary.goal_update, summary.goal_episodes, summary.goal_seconds) == (30, 130, 7.0)
    assert summary.reached == 3 and summary.median_time == pytest.approx(5.035)
    assert summary.median_gap == pytest.approx(5.035 / 4.94 - 1)
    assert summary.steps_per_second == pytest.approx(4 * 200 / 2.0)
    assert summary.live_fraction == pytest.approx(0.75)
    strict = evaluation.summarize(result, reference_time=4.94, fraction=1.0)
    assert strict.goal_update is None
    text = evaluation.format_summary(summary)
    assert "3/4" in text and "gap +1.92%" in text and "update 30" in text
    # The kept policies: each seed's best time so far (seed 2 arrives at point 3 only, seed
    # 3 keeps its 5.05 of point 2), median of 5.0, 5.02, 5.05, 5.05.
    kept = evaluation.summarize(result, reference_time=4.94, fraction=1.0, policy="best")
    assert kept.reached == 4 and kept.median_time == pytest.approx(5.035)
    assert kept.goal_update == 30
    assert evaluation.format_kept(kept).endswith("4/4 arrive, median 5.0350 (optimum 4.9400, "
                                                 "gap +1.92%)")


def test_the_gap_is_measured_on_the_reflown_path():
    result = evaluation.evaluate(_policy_heading(1), CFG,
                                 reference=(OPTIMAL_TIME, np.stack([START, ENTRY])))
    assert bool(result.reflown_reached)
    assert float(result.reflown_time) == pytest.approx(float(result.arrival_time), rel=1e-5)
    assert result.reflown.positions.shape == result.path.shape


def test_refly_with_the_same_substeps_repeats_the_flight_exactly():
    flights = evaluation.evaluate(_policy_heading(1), CFG).trajectory
    again = evaluation.refly(flights, CFG.env, refinement=1)
    np.testing.assert_array_equal(again.positions, flights.positions)
    np.testing.assert_array_equal(again.arrival_time, flights.arrival_time)


def test_refly_exposes_a_flight_that_does_not_resolve_its_field():
    import dataclasses
    import warnings

    import apnjax
    from apnjax import env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", env.UnresolvedFieldWarning)
        coarse = dataclasses.replace(apnjax.preset("grf4-I").env, substeps=1)
    flight = env.rollout(jax.random.key(0), coarse, lambda key, obs: jnp.int32(7))
    fine = evaluation.refly(flight, coarse, refinement=16)
    end = lambda t: np.asarray(t.positions)[int(t.length)]  # noqa: E731
    assert np.linalg.norm(end(fine) - end(flight)) > 0.1
    resolved = env.rollout(jax.random.key(0), apnjax.preset("grf4-I").env,
                           lambda key, obs: jnp.int32(7))
    again = evaluation.refly(resolved, apnjax.preset("grf4-I").env, refinement=4)
    assert np.linalg.norm(end(again) - end(resolved)) < 1e-3


def test_the_best_policy_is_refused_where_one_noisy_flight_chose_it():
    noisy = config.fast(dataclasses.replace(SMALL, translational_diffusion=0.01), **TINY)
    result = training.TrainResult(noisy, None, None, None, np.zeros(0))
    with pytest.raises(ValueError, match="lucky draw"):
        evaluation.evaluate(result, policy="best")
    with pytest.raises(ValueError, match="policy must be one of"):
        evaluation.evaluate(result, policy="greedy")
    with pytest.raises(ValueError, match="needs a TrainResult"):
        evaluation.evaluate({"params": {}}, config=noisy, policy="best")
    with pytest.raises(ValueError, match="policy must be one of"):
        evaluation.summarize(result, policy="last")


def _nearest_mean_heading(logits: np.ndarray) -> np.ndarray:
    """NumPy reference: the index of the heading nearest the softmax's mean direction."""
    n = logits.shape[-1]
    weights = np.exp(logits - logits.max(axis=-1, keepdims=True))
    weights /= weights.sum(axis=-1, keepdims=True)
    angles = 2 * np.pi * np.arange(n) / n
    direction = np.arctan2(weights @ np.sin(angles), weights @ np.cos(angles))
    return np.mod(np.round(direction / (2 * np.pi) * n).astype(int), n)


def test_the_mean_rule_takes_the_heading_nearest_the_policys_mean_direction():
    logits = 2.0 * jax.random.normal(jax.random.key(3), (200, 8))
    np.testing.assert_array_equal(policy_head.greedy(logits, CFG.env, "mean"),
                                  _nearest_mean_heading(np.asarray(logits, np.float64)))
    np.testing.assert_array_equal(policy_head.greedy(logits, CFG.env),
                                  np.argmax(np.asarray(logits), axis=-1))
    # Half the mass east, half north: the mean is the diagonal, which neither mode is.
    split = jnp.zeros(8).at[0].set(50.0).at[2].set(50.0)
    assert int(policy_head.greedy(split, CFG.env, "mean")) == 1
    assert int(policy_head.greedy(split, CFG.env, "mode")) == 0
    # A uniform policy has no mean direction: its mode stands.
    assert int(policy_head.greedy(jnp.zeros(8), CFG.env, "mean")) == 0


def test_evaluate_reads_each_cells_heading_by_the_chosen_rule():
    params = _policy_heading(0)
    params["params"]["logits"]["bias"] = jnp.zeros(8).at[0].set(50.0).at[2].set(50.0)
    by_mode = evaluation.evaluate(params, CFG, greedy="mode")
    by_mean = evaluation.evaluate(params, config.replace(CFG, greedy="mode"), greedy="mean")
    in_config = evaluation.evaluate(params, CFG)
    assert not bool(by_mode.reached)
    assert bool(by_mean.reached)
    assert float(by_mean.arrival_time) == pytest.approx(OPTIMAL_TIME, abs=1e-5)
    np.testing.assert_array_equal(in_config.path, by_mean.path)
    with pytest.raises(ValueError, match="greedy must be one of"):
        evaluation.evaluate(params, CFG, greedy="median")
    with pytest.raises(ValueError, match="greedy must be one of"):
        config.replace(CFG, greedy="argmax")

