"""apnjax.polish: coordinate descent on a greedy cell table by exact flights."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train import _fast, _leaves_equal, _paper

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


def _visited(table, params=STILL):
    """The distinct cells a table's flight visits (its live steps' starts), in order."""
    flight = env.rollout(jax.random.key(0), params, lambda _, cell: jnp.asarray(table)[cell])
    cells = np.asarray(env.cell_index(flight.positions[:-1], params))[np.asarray(flight.live)]
    return list(dict.fromkeys(cells.tolist()))


def test_a_round_changes_only_cells_the_path_visits():
    # 12 degrees off: the path leaves the domain; turning every cell at once would fly the
    # straight line, but a round may turn only the cells this path visits.
    tilted = np.full(STILL.n_cells, 2)
    polished = polishing.polish_table(tilted, STILL, max_rounds=1, inherit=False)
    changed = np.flatnonzero(np.asarray(polished.table) != tilted)
    assert int(polished.rounds) == 1 and changed.size > 0
    assert set(changed) <= set(_visited(tilted))


def test_inheriting_a_round_also_sets_only_the_cells_the_new_path_enters():
    table = _wiggly_table()  # it arrives, so the round inherits
    polished = polishing.polish_table(table, STILL, max_rounds=1, inherit=True)
    changed = set(np.flatnonzero(np.asarray(polished.table) != table))
    assert int(polished.rounds) == 1
    old, new = set(_visited(table)), set(_visited(polished.table))
    assert changed <= old | new and changed & (new - old)


def test_an_inheriting_flight_keeps_a_cells_heading_when_the_path_comes_back():
    # East from the start cell (10) into cell 14, which inherits east; cell 18 sends the
    # path north-west, back into 14, which must send it east again (its inherited heading,
    # not the north-west it came in with): the path climbs the 14/18 border to the target.
    params = dataclasses.replace(STILL, target=(1.0, 0.35), target_radius=0.15)
    table = np.zeros(params.n_cells, np.int32)
    table[18] = 20
    visited = np.isin(np.arange(params.n_cells), [10, 18])
    time, entered, headings, count = polishing._inheriting_flight(
        lambda cell: jnp.asarray(table)[cell], jnp.asarray(visited), params)
    np.testing.assert_array_equal(np.asarray(entered)[:int(count)], [14])
    np.testing.assert_array_equal(np.asarray(headings)[:int(count)], [0])
    filled = np.where(np.arange(params.n_cells) == 14, 0, table)
    flight = env.rollout(jax.random.key(0), params, lambda _, cell: jnp.asarray(filled)[cell])
    cells = np.asarray(env.cell_index(flight.positions[:-1], params))[np.asarray(flight.live)]
    assert list(cells).count(14) > list(cells).index(18) - list(cells).index(14)  # came back
    assert bool(flight.arrived) and float(time) == float(flight.time)


@pytest.mark.parametrize("table", [np.full(STILL.n_cells, 1), np.full(STILL.n_cells, 2),
                                   np.full(STILL.n_cells, 30)],
                         ids=["arrives", "leaves", "times-out"])
def test_an_inheriting_flight_over_visited_cells_only_is_the_tables_flight(table):
    everywhere = jnp.ones(STILL.n_cells, bool)
    time, _, _, count = polishing._inheriting_flight(lambda cell: jnp.asarray(table)[cell],
                                                     everywhere, STILL)
    flight = env.rollout(jax.random.key(0), STILL, lambda _, cell: jnp.asarray(table)[cell])
    assert int(count) == 0 and float(time) == float(flight.arrival_time)


def test_a_move_changes_only_visited_cells_however_long_its_run_is():
    cells, valid = jnp.array([5, 2, 7, 4, 0]), jnp.array([True, True, True, True, False])
    rank = polishing._visit_ranks(cells, valid, 10)
    table = jnp.zeros(10, jnp.int32)

    def moved(first, length, offset, move):
        kind = polishing.MOVES.index(move)
        return np.asarray(jax.vmap(lambda c: polishing._moved(
            table, rank, first, length, offset, kind, c, 8))(jnp.arange(10)))

    np.testing.assert_array_equal(moved(1, 1000, 3, "turn"), [0, 0, 3, 0, 3, 0, 0, 3, 0, 0])
    np.testing.assert_array_equal(moved(0, 1, -1, "turn"), [0, 0, 0, 0, 0, 7, 0, 0, 0, 0])
    # A bump turns the run and the next run of its length back; a shift leaves a stretch
    # of that length between them.
    np.testing.assert_array_equal(moved(0, 1, 2, "bump"), [0, 0, 6, 0, 0, 2, 0, 0, 0, 0])
    np.testing.assert_array_equal(moved(1, 2, 1, "bump"), [0, 0, 1, 0, 7, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(moved(0, 1, 1, "shift"), [0, 0, 0, 0, 0, 1, 0, 7, 0, 0])
    np.testing.assert_array_equal(moved(0, 2, 1, "shift"), [0, 0, 1, 0, 0, 1, 0, 0, 0, 0])


def _reference_round(table, params, max_offset, moves, inherit):
    """One round of ``polish_table``, written out in NumPy: every move's table built, every
    table flown step by step (inheriting cells filled on first entry), the soonest kept."""
    table = np.asarray(table)
    order = _visited(table, params)
    visited = np.zeros(params.n_cells, bool)
    visited[order] = True
    offsets = [-k for k in range(1, max_offset + 1)] + list(range(1, max_offset + 1))
    lengths = [1]
    while lengths[-1] < params.max_steps:
        lengths.append(2 * lengths[-1])
    candidates, kinds = [], []
    for first in range(len(order)):
        for length in lengths:
            for offset in offsets:
                for kind in sorted(polishing.MOVES.index(move) for move in moves):
                    moved = table.copy()
                    back_from = 2 * length if polishing.MOVES[kind] == "shift" else length
                    for place, cell in enumerate(order):
                        place -= first
                        if 0 <= place < length:
                            moved[cell] += offset
                        if kind and back_from <= place < back_from + length:
                            moved[cell] -= offset
                    candidates.append(moved % params.n_headings)
                    kinds.append(polishing.MOVES[kind])
    tables = np.stack(candidates)
    n = tables.shape[0]
    step = jax.jit(jax.vmap(lambda state, action: env.step(jax.random.key(0), state, action,
                                                           params)))
    state = env.EnvState(position=jnp.tile(jnp.asarray(params.start, jnp.float32), (n, 1)),
                         step=jnp.zeros(n, jnp.int32), time=jnp.zeros(n, jnp.float32),
                         target=None)
    done, arrived = np.zeros(n, bool), np.zeros(n, bool)
    entered = np.zeros_like(tables, bool)
    previous = np.zeros(n, np.int64)
    for _ in range(params.max_steps):
        cells = np.asarray(env.cell_index(state.position, params))
        rows = np.arange(n)
        if inherit:
            new = ~done & ~visited[cells] & ~entered[rows, cells]
            tables[rows[new], cells[new]] = previous[new]
            entered[rows[new], cells[new]] = True
        headings = tables[rows, cells]
        _, next_state, _, terminated, _, info = step(state, jnp.asarray(headings, jnp.int32))
        live = ~done

        def hold(new, old, live=live):
            return jnp.where(jnp.reshape(jnp.asarray(live), (-1,) + (1,) * (new.ndim - 1)),
                             new, old)

        state = jax.tree.map(hold, next_state, state)
        arrived |= live & np.asarray(info["arrived"])
        done |= live & np.asarray(terminated)
        previous = np.where(live, headings, previous)
    times = np.where(arrived, np.asarray(state.time), np.inf)
    flight = env.rollout(jax.random.key(0), params, lambda _, cell: jnp.asarray(table)[cell])
    before = float(flight.arrival_time)
    best = int(np.argmin(times))
    if times[best] < before * (1 - polishing._RELATIVE_TOLERANCE):
        return tables[best], float(times[best]), kinds[best]
    return table, before, None


def test_a_path_that_does_not_arrive_is_searched_with_the_tables_own_headings():
    # 12 degrees off, the path leaves the domain: inheriting waits until a path arrives.
    tilted = np.full(STILL.n_cells, 2)
    inheriting = polishing.polish_table(tilted, STILL, max_rounds=1, inherit=True)
    plain = polishing.polish_table(tilted, STILL, max_rounds=1, inherit=False)
    assert not np.isfinite(float(plain.time_before)) and np.isfinite(float(plain.time_after))
    np.testing.assert_array_equal(np.asarray(inheriting.table), np.asarray(plain.table))
    assert float(inheriting.time_after) == float(plain.time_after)


def _wiggly_table(seed: int = 2) -> np.ndarray:
    """Random headings everywhere but along the path, where they lie within 18 degrees of
    the target's direction: an arriving path whose best move depends on the kinds of move
    and on inheriting (as the NumPy reference shows for this seed)."""
    rng = np.random.default_rng(seed)
    table = rng.integers(0, 60, STILL.n_cells)
    near = rng.choice([57, 58, 59, 1, 2, 3], STILL.n_cells)
    for _ in range(6):
        path = _visited(table)
        table[path] = near[path]
    return table


@functools.cache
def _wiggly_round(inherit, moves):
    """The NumPy reference's round on the wiggly table (computed once a case)."""
    return _reference_round(_wiggly_table(), STILL, 2, moves, inherit)


ROUND_CASES = [(False, polishing.MOVES), (True, polishing.MOVES), (True, ("turn",)),
               (False, ("turn",)), (False, ("bump", "shift"))]


@pytest.mark.parametrize("inherit, moves", ROUND_CASES)
def test_one_round_is_the_best_of_every_move_flown_in_numpy(inherit, moves):
    table = _wiggly_table()
    assert np.isfinite(float(env.rollout(jax.random.key(0), STILL,
                                         lambda _, c: jnp.asarray(table)[c]).arrival_time))
    expected_table, expected_time, _ = _wiggly_round(inherit, moves)
    polished = polishing.polish_table(table, STILL, max_rounds=1, moves=moves,
                                      inherit=inherit)
    assert int(polished.rounds) == 1
    assert float(polished.time_after) == pytest.approx(expected_time, rel=1e-6)
    np.testing.assert_array_equal(np.asarray(polished.table), expected_table)


def test_the_wiggly_tables_best_move_depends_on_the_moves_and_on_inheriting():
    # What makes the round test above able to fail for a wrong bump, shift or inheritance.
    rounds = {case: _wiggly_round(*case) for case in ROUND_CASES}
    assert rounds[(False, polishing.MOVES)][2] in ("bump", "shift")
    assert rounds[(True, polishing.MOVES)][2] in ("bump", "shift")
    inheriting, plain = rounds[(True, polishing.MOVES)][0], rounds[(False, polishing.MOVES)][0]
    assert np.any(inheriting != plain)
    assert np.any(inheriting != rounds[(True, ("turn",))][0])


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
    uncut = polishing._polish_tables(jnp.asarray(old_table), trained.config.env, 2, 500,
                                     held_only=True, kinds=(0, 1, 2), inherit=True)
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


def test_polish_policies_polishes_the_final_and_the_kept_policy(trained):
    both = polishing.polish_policies(trained)
    final = apnjax.polish(trained, policy="final")
    kept = apnjax.polish(final.result, policy="best")
    assert np.all(np.asarray(both.arrival_time) < np.asarray(trained.arrival_time))
    kept_before, kept_after = (np.asarray(r.state.best.time) for r in (trained, both))
    arrived = np.isfinite(kept_before)  # a kept policy that never arrived may stay so
    assert arrived.any() and np.all(kept_after[arrived] < kept_before[arrived])
    for policy in apnjax.training.POLICIES:
        _leaves_equal(both.policy_params(policy), kept.result.policy_params(policy))
    np.testing.assert_array_equal(_table(trained, both.params), final.table)
    np.testing.assert_array_equal(_table(trained, both.best_params), kept.table)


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
    for moves in ((), ("turn", "spin")):
        with pytest.raises(ValueError, match="moves"):
            apnjax.polish(trained, moves=moves)
    for moves in ("turn", None):
        with pytest.raises(TypeError, match="moves"):
            apnjax.polish(trained, moves=moves)
    with pytest.raises(TypeError, match="inherit"):
        apnjax.polish(trained, inherit=1)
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
