"""apnjax.polish: coordinate descent on a greedy cell table by exact flights."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train import _fast, _paper

import apnjax
from apnjax import env, fields, polishing
from apnjax.agents import cell_batch, networks

# Still water, a target straight ahead along heading 0: the fastest path of all is the
# straight line, T = 5 - 0.6 = 4.4.
STILL = env.EnvParams(field=fields.linear(0.0), domain=(-1.0, 6.0, -1.0, 1.0), start=(0.0, 0.0),
                      target=(5.0, 0.0), target_radius=0.6, resolution=(14, 4), dt=0.1,
                      max_steps=100)


def test_in_still_water_it_straightens_a_tilted_path_to_the_straight_line():
    tilted = np.ones(STILL.n_cells, np.int64)  # 6 degrees off everywhere
    polished = polishing.polish_table(tilted, STILL)
    assert float(polished.time_before) > 4.4 + 1e-3
    assert float(polished.time_after) == pytest.approx(4.4, rel=2e-5)  # float32 flights
    assert int(polished.rounds) > 0
    flight = env.rollout(jax.random.key(0), STILL, lambda _, cell: polished.table[cell])
    assert bool(flight.arrived) and float(flight.time) == float(polished.time_after)


def test_a_round_changes_only_cells_the_path_visits():
    # 12 degrees off: the path leaves the domain; turning every cell at once would fly the
    # straight line, but a round may turn only the cells this path visits.
    tilted = np.full(STILL.n_cells, 2)
    flight = env.rollout(jax.random.key(0), STILL, lambda _, cell: jnp.asarray(tilted)[cell])
    visited = np.unique(np.asarray(env.cell_index(flight.positions[:-1], STILL))[
        np.asarray(flight.live)])
    polished = polishing.polish_table(tilted, STILL, max_rounds=1)
    changed = np.flatnonzero(np.asarray(polished.table) != tilted)
    assert int(polished.rounds) == 1 and changed.size > 0
    assert set(changed) <= set(visited)


def test_a_run_turns_only_visited_cells_however_long_it_is():
    cells, valid = jnp.array([5, 2, 7, 0, 0]), jnp.array([True, True, True, False, False])
    rank = polishing._visit_ranks(cells, valid, 10)
    table = jnp.zeros(10, jnp.int32)
    turned = jax.vmap(lambda c: polishing._turned(table, rank, 1, 2**30, 3, c, 8))(
        jnp.arange(10))
    np.testing.assert_array_equal(turned, [0, 0, 3, 0, 0, 0, 0, 3, 0, 0])
    first_only = jax.vmap(lambda c: polishing._turned(table, rank, 0, 1, -1, c, 8))(
        jnp.arange(10))
    np.testing.assert_array_equal(first_only, [0, 0, 0, 0, 0, 7, 0, 0, 0, 0])


def test_a_batch_of_tables_polishes_as_each_table_alone():
    tables = np.stack([np.ones(STILL.n_cells, np.int64), np.full(STILL.n_cells, 59)])
    batched = polishing.polish_table(tables, STILL, max_rounds=5)
    for i, table in enumerate(tables):
        alone = polishing.polish_table(table, STILL, max_rounds=5)
        np.testing.assert_array_equal(batched.table[i], alone.table)
        assert float(batched.time_after[i]) == float(alone.time_after)
        assert int(batched.rounds[i]) == int(alone.rounds) <= 5


def test_no_rounds_leaves_the_table_as_it_was():
    table = np.ones(STILL.n_cells, np.int64)
    polished = polishing.polish_table(table, STILL, max_rounds=0)
    np.testing.assert_array_equal(polished.table, table)
    assert int(polished.rounds) == 0
    assert float(polished.time_after) == float(polished.time_before)


@pytest.fixture(scope="module")
def trained():
    """Two seeds of test_train's fast configuration, trained a little longer."""
    return apnjax.train(_fast(n_updates=8), seeds=2, progress=False)


def _table(result, variables):
    actor = cell_batch.networks_for(result.config).actor
    return np.asarray(polishing.greedy_table(actor, variables, result.config.env,
                                             result.config.greedy))


def test_a_polished_policy_is_never_slower_and_its_network_computes_the_table(trained,
                                                                              tmp_path):
    polished = apnjax.polish(trained)
    before, after = np.asarray(polished.time_before), np.asarray(polished.time_after)
    np.testing.assert_array_equal(before, np.asarray(trained.arrival_time))
    assert np.all(np.asarray(polished.rounds) > 0) and np.all(after < before)
    # The network itself now computes the polished headings and flies the polished path.
    new_params = polished.result.params
    np.testing.assert_array_equal(_table(trained, new_params), polished.table)
    np.testing.assert_array_equal(np.asarray(polished.result.arrival_time), after)
    old_table = _table(trained, trained.params)
    changed = old_table != np.asarray(polished.table)
    np.testing.assert_array_equal(changed.sum(axis=-1), polished.changed)
    # Cells whose heading did not change keep their rows bit for bit.
    old_rows, new_rows = networks.table(trained.params), networks.table(new_params)
    np.testing.assert_array_equal(np.asarray(new_rows)[~changed], np.asarray(old_rows)[~changed])
    # The kept policy and the critic are untouched.
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)),
                                     polished.result.best_params, trained.best_params))
    assert polished.result.state.critic is trained.state.critic
    # Saved and loaded, it is the same policy.
    apnjax.save(polished.result, tmp_path / "polished.apnjax")
    loaded = apnjax.load(tmp_path / "polished.apnjax")
    np.testing.assert_array_equal(_table(trained, loaded.params), polished.table)


def test_polish_tries_only_headings_the_network_holds_and_its_cut_flights_miss_nothing(
        trained):
    polished = apnjax.polish(trained)
    old_table = _table(trained, trained.params)
    for seed in range(old_table.shape[0]):
        assert set(np.asarray(polished.table[seed])) <= set(old_table[seed])
    # With every flight to the full episode limit the search keeps the same changes, since
    # an arriving seed keeps only changes that arrive sooner than its own path.
    arriving = np.isfinite(np.asarray(trained.arrival_time))
    assert arriving.any()
    uncut = polishing._polish_tables(jnp.asarray(old_table), trained.config.env, 3, 500,
                                     held_only=True)
    np.testing.assert_array_equal(np.asarray(uncut.table)[arriving],
                                  np.asarray(polished.table)[arriving])
    np.testing.assert_array_equal(np.asarray(uncut.time_after)[arriving],
                                  np.asarray(polished.time_after)[arriving])


def test_polishing_a_polished_policy_changes_nothing(trained):
    once = apnjax.polish(trained, max_rounds=3)
    fully = apnjax.polish(trained)
    again = apnjax.polish(fully.result)
    np.testing.assert_array_equal(np.asarray(again.rounds), 0)
    np.testing.assert_array_equal(np.asarray(again.table), np.asarray(fully.table))
    assert np.all(np.asarray(once.rounds) <= 3)
    assert np.all(np.asarray(fully.time_after) <= np.asarray(once.time_after))


def test_polishing_the_kept_policy_replaces_it_and_its_time(trained):
    polished = apnjax.polish(trained, policy="best")
    np.testing.assert_array_equal(_table(trained, polished.result.best_params),
                                  polished.table)
    np.testing.assert_array_equal(np.asarray(polished.result.state.best.time),
                                  np.asarray(polished.time_after))
    assert polished.result.params is trained.params
    assert np.any(np.asarray(polished.changed) > 0)


def test_the_paper_recipes_policy_is_polished_the_same_way():
    result = apnjax.train(_paper(), seeds=2, progress=False)
    polished = apnjax.polish(result)
    np.testing.assert_array_equal(_table(result, polished.result.params), polished.table)
    np.testing.assert_array_equal(np.asarray(polished.result.arrival_time),
                                  np.asarray(polished.time_after))


def test_polish_refuses_what_one_flight_cannot_judge(trained):
    with pytest.raises(TypeError, match="TrainResult"):
        apnjax.polish(trained.params)
    with pytest.raises(ValueError, match="policy"):
        apnjax.polish(trained, policy="latest")
    with pytest.raises(ValueError, match="max_offset"):
        apnjax.polish(trained, max_offset=0)
    with pytest.raises(ValueError, match="n_headings / 2"):
        apnjax.polish(trained, max_offset=4)  # 8 headings
    with pytest.raises(ValueError, match="max_rounds"):
        apnjax.polish(trained, max_rounds=-1)
    with pytest.raises(TypeError, match="max_offset"):
        apnjax.polish(trained, max_offset=1.5)
    for change, match in ((dict(rotational_diffusion=0.1), "deterministic"),
                          (dict(n_headings=None), "finite heading set"),
                          (dict(observation=("position",)), "cell policy"),
                          (dict(start_box=(-0.5, 0.5, -0.5, 0.5)), "start_box"),
                          (dict(target_box=(4.0, 5.0, -0.5, 0.5)), "target_box")):
        with pytest.raises(ValueError, match=match):
            polishing.check_polishable(dataclasses.replace(STILL, **change))
    with pytest.raises(TypeError, match="EnvParams"):
        polishing.check_polishable(apnjax.preset("linear-I"))


def test_polish_table_refuses_a_table_that_is_not_one():
    with pytest.raises(ValueError, match="n_cells"):
        polishing.polish_table(np.zeros(STILL.n_cells - 1, np.int64), STILL)
    with pytest.raises(ValueError, match="heading indices"):
        polishing.polish_table(np.full(STILL.n_cells, 60), STILL)
    with pytest.raises(ValueError, match="heading indices"):
        polishing.polish_table(np.zeros(STILL.n_cells), STILL)
    with pytest.raises(ValueError, match="max_steps"):
        polishing.polish_table(np.zeros(STILL.n_cells, np.int64), STILL, max_steps=0)
