"""Polishing a learned cell policy by exact flights: coordinate descent on its greedy table.

A cell policy's greedy path is one deterministic flight, so in a deterministic environment
the effect of changing headings is known exactly by flying the path again. ``polish`` does
that from a trained policy. A round flies the greedy path and takes the distinct cells it
visits, in the order visited. For every run of them (each start; lengths 1, 2, 4, ... up to
all), every turn of 1 to ``max_offset`` headings either way and every kind of move, it flies
the path with the move made:

- ``"turn"``: the run is turned;
- ``"bump"``: the run is turned and the next run of the same length turned back, so the path
  is set aside over that stretch and goes on in its old direction;
- ``"shift"``: the same, with a stretch of that length between the turn and the turn back.

It keeps the change that arrives soonest, if that beats the current path, and starts again,
until no change helps (a local optimum) or after ``max_rounds``. A move sets the path into
cells it did not visit before, whose headings the training never shaped; with ``inherit``
(the default) such a cell takes, when the path first enters it, the heading of the step
before, so a path set aside goes on as it was flying instead of at a heading its new cells
happen to hold. Inheriting starts once the path arrives: a path that does not is searched
with the policy's own headings in its new cells, which know the way to the target better
than the heading it is lost on.

Why: a policy-gradient learner sees a heading's worth only through sampled returns. Along
linear-I's learned path, one heading (6 degrees) nearer the optimum's saves about 0.01% of
T* a step, far below the spread of the returns it is measured in; the learned paths aim
inside the target ball and stay there (BENCHMARKS.md, "Polishing the greedy path by exact
flights" and the sections before it). Exact flights see such differences at once. Turns
alone stop at a local optimum (linear-I: medians +0.36-0.43% against the +0.08% of a cell
policy built from exact optima). Inferred: a turn sends the whole rest of the path into new
cells, whose trained headings it then flies. Bumps and shifts, with inherited headings, move
the path sideways and keep the rest of it, and reach +0.15-0.19% (BENCHMARKS.md, "Moves that
set the path aside").

The tables of a batch (the seeds) are searched one after another, each for its own number
of rounds; a round's flights (thousands: every run, turn and move) are vmapped.

This is not learning from exploration: it is a local search that reads only the arrival
time of the greedy flight (what ``apnjax.evaluate`` reports; not the reward, so it also
ranks paths the paper's whole-step reward cannot tell apart), a departure from the paper's
method to be named wherever its figures are reported. The polished policy is still a cell
policy of the trained network: a changed cell takes the table row of a cell whose greedy
heading is the new one, so the network computes exactly the polished headings, and
``apnjax.evaluate`` and ``save`` work on the result as on any other (the optimiser's moments
of a changed row stay its own, should training be resumed from it).

    result = apnjax.train(config.fast(env), seeds=20)
    polished = apnjax.polish(result)
    apnjax.evaluate(polished.result, reference=optimum)
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks, evaluation, training
from apnjax import env as environment
from apnjax.agents import cell_batch, networks, policy_head
from apnjax.env import EnvParams

Array = jax.Array

# A change is kept only if it arrives sooner by more than this fraction of the current time:
# about ten float32 roundings of an arrival time, so that rounding noise is never "improved".
_RELATIVE_TOLERANCE = 1e-6
# Steps beyond the slowest arriving greedy path that a polishing flight may take.
_SPARE_STEPS = 16

# The kinds of move a round tries (see the module); a move's kind is its index here.
MOVES = ("turn", "bump", "shift")


class Polished(NamedTuple):
    """The outcome of ``polish``: arrays carry the result's leading seed axis.

    Attributes:
        result: the ``TrainResult`` with the polished policy in place of the one polished
            (``params`` and ``greedy`` for ``policy="final"``; ``best_params`` and the kept
            time for ``"best"``).
        table: (seeds, n_cells) the polished greedy heading of every cell.
        time_before: the greedy flight's arrival time before polishing (inf: it did not
            arrive), in the training environment.
        time_after: the same after polishing.
        rounds: how many changes were kept (one a round).
        changed: how many cells' headings differ from the trained policy's.
    """

    result: object
    table: Array
    time_before: Array
    time_after: Array
    rounds: Array
    changed: Array


class TablePolish(NamedTuple):
    """``polish_table``'s outcome for one table (or a batch of them).

    Attributes:
        table: the polished heading table.
        time_before, time_after: the greedy flight's arrival time before and after (inf:
            it does not arrive).
        rounds: how many changes were kept.
    """

    table: Array
    time_before: Array
    time_after: Array
    rounds: Array


def check_polishable(params: EnvParams) -> None:
    """What polishing needs of an environment.

    Raises:
        TypeError: ``params`` is not an ``EnvParams``.
        ValueError: continuous headings, noise, an observation other than the cell, or a
            start or target box (a polished path serves one start and one target).
    """
    if not isinstance(params, EnvParams):
        raise TypeError(f"params must be an apnjax EnvParams, got {type(params).__name__}")
    if params.continuous_headings:
        raise ValueError("polish needs a finite heading set (n_headings), not continuous "
                         "headings")
    if params.stochastic:
        raise ValueError("polish needs a deterministic environment (translational_diffusion "
                         "and rotational_diffusion None): one flight must tell a change's "
                         "worth")
    if not params.sees_cell:
        raise ValueError(f"polish needs a cell policy (observation ('cell',)), got "
                         f"observation {params.observation}")
    if params.start_box is not None or params.target_box is not None:
        raise ValueError("polish improves the path from one start to one target: the "
                         "environment has a start_box or target_box")


def _check_settings(max_offset, max_rounds, n_headings: int, moves, inherit) -> tuple:
    """Checks the search's settings; returns ``moves`` as a tuple of kind indices."""
    _checks.integer_at_least("max_offset", max_offset, 1)
    if 2 * max_offset >= n_headings:
        raise ValueError(f"max_offset must be below n_headings / 2 = {n_headings / 2:g}, "
                         f"got {max_offset}")
    _checks.integer_at_least("max_rounds", max_rounds, 0)
    if isinstance(moves, str) or not isinstance(moves, (tuple, list)):
        raise TypeError(f"moves must be a tuple or list of names from {MOVES}, got "
                        f"{moves!r}")
    if not moves:
        raise ValueError(f"moves must name at least one of {MOVES}, got {moves!r}")
    for move in moves:
        _checks.one_of("moves", move, MOVES)
    if not isinstance(inherit, (bool, np.bool_)):
        raise TypeError(f"inherit must be a bool, got {type(inherit).__name__}")
    return tuple(sorted({MOVES.index(move) for move in moves}))


def _flight_time(table: Array, params: EnvParams) -> tuple[Array, environment.Trajectory]:
    trajectory = environment.rollout(jax.random.key(0), params, lambda _, cell: table[cell])
    return jnp.where(trajectory.arrived, trajectory.time, jnp.inf), trajectory


def _visited_cells(trajectory: environment.Trajectory, params: EnvParams):
    """(cells, valid): the distinct cells the flight's live steps start in, in the order
    first visited, padded to the episode limit (``max_steps``) with invalid entries."""
    cells = jax.vmap(lambda position: environment.cell_index(position, params))(
        trajectory.positions[:-1])
    steps = cells.shape[0]
    earlier = jnp.tril(cells[:, None] == cells[None, :], k=-1).any(axis=1)
    first = trajectory.live & ~earlier
    (where,) = jnp.nonzero(first, size=steps, fill_value=0)
    return cells[where], jnp.arange(steps) < first.sum()


def _run_lengths(steps: int) -> np.ndarray:
    """The lengths of the runs of visited cells a round shifts: 1, 2, 4, ... up to the
    first that spans every step."""
    return 2 ** np.arange(int(np.ceil(np.log2(max(steps, 1)))) + 1)


def _visit_ranks(cells: Array, valid: Array, n_cells: int) -> Array:
    """(n_cells,) each visited cell's place in the order visited (``_visited_cells``); the
    unvisited cells' lies past every run."""
    return jnp.full(n_cells, jnp.iinfo(jnp.int32).max, jnp.int32).at[
        jnp.where(valid, cells, n_cells)].set(jnp.arange(cells.shape[0]), mode="drop")


def _moved(table: Array, rank: Array, first, length, offset, kind, cell, n_headings: int):
    """Cell ``cell``'s heading after a move (kind: the index in ``MOVES``): the run
    [first, first + length) of visited cells (by their ``rank``) turned by ``offset``
    headings; for a bump the next ``length`` cells turned by ``-offset``, for a shift the
    ``length`` cells after a stretch of ``length`` more."""
    place = rank[cell] - first  # an unvisited cell's lies past every run
    turned = (place >= 0) & (place < length)
    back_from = jnp.where(kind == MOVES.index("shift"), 2 * length, length)
    back = (kind != MOVES.index("turn")) & (place >= back_from) & (place < back_from + length)
    heading = table[cell] + jnp.where(turned, offset, 0) - jnp.where(back, offset, 0)
    return heading % n_headings


def _inheriting_flight(cell_heading, visited: Array, params: EnvParams):
    """The greedy flight where a cell with ``visited[cell]`` takes ``cell_heading(cell)`` and
    any other cell, on the path's first entry, the heading of the step before (which it keeps
    on a revisit). The start cell must be visited: the first step has no step before.

    Returns:
        (arrival time or inf, entered, headings, count): the first ``count`` entries of
        ``entered`` are the cells that inherited, ``headings`` what they took.

    Its own scan, not ``environment.rollout``: a rollout's policy sees only the cell, and
    inheriting needs a memory carried from step to step (the claimed cells).
    """
    slots = params.max_steps
    state = environment.EnvState(position=jnp.asarray(params.start, jnp.float32),
                                 step=jnp.int32(0), time=jnp.float32(0.0), target=None)

    def one_step(carry, _):
        state, done, arrived, previous, entered, headings, count = carry
        cell = environment.cell_index(state.position, params)
        match = (entered == cell) & (jnp.arange(slots) < count)
        unclaimed = ~visited[cell] & ~match.any()
        heading = jnp.where(visited[cell], cell_heading(cell),
                            jnp.where(unclaimed, previous, headings[jnp.argmax(match)]))
        record = ~done & unclaimed
        entered = jnp.where(record, entered.at[count].set(cell), entered)
        headings = jnp.where(record, headings.at[count].set(heading), headings)
        _, next_state, _, terminated, _, info = environment.step(
            jax.random.key(0), state, heading, params)
        live = ~done
        state = jax.tree.map(lambda new, old: jnp.where(live, new, old), next_state, state)
        arrived = arrived | (live & info["arrived"])
        done = done | (live & terminated)
        return (state, done, arrived, jnp.where(live, heading, previous), entered, headings,
                count + record), None

    empty = jnp.zeros(slots, jnp.int32)
    start = (state, jnp.bool_(False), jnp.bool_(False), jnp.int32(0), empty, empty,
             jnp.int32(0))
    (state, _, arrived, _, entered, headings, count), _ = jax.lax.scan(
        one_step, start, None, length=slots)
    return jnp.where(arrived, state.time, jnp.inf), entered, headings, count


def _polish_one(table: Array, params: EnvParams, max_offset: int, max_rounds: int,
                held_only: bool, kinds: tuple, inherit: bool):
    n_headings, n_cells = params.n_headings, params.n_cells
    offsets = jnp.concatenate([-jnp.arange(1, max_offset + 1), jnp.arange(1, max_offset + 1)])
    # In a network's table a heading that no cell holds has no row to take (see ``polish``).
    # Inherited headings need no check: each is one a moved or kept visited cell holds (the
    # start cell is always visited, so no path inherits the flight's initial 0).
    held = jnp.zeros(n_headings, bool).at[table].set(True) | (not held_only)

    def arrival(cell_heading, visited):
        if inherit:
            return _inheriting_flight(cell_heading, visited, params)[0]
        return environment.rollout(jax.random.key(0), params,
                                   lambda _, cell: cell_heading(cell)).arrival_time

    def best_change(table, time, trajectory):
        """The table after the move whose flight arrives soonest (inherited cells filled)."""
        cells, valid = _visited_cells(trajectory, params)
        steps = cells.shape[0]  # the episode limit: visited cells padded to it
        rank = _visit_ranks(cells, valid, n_cells)
        # A path that does not arrive yet is better guided to the target by the headings
        # the policy learned in its new cells: inheriting starts once it arrives.
        visited = jnp.zeros(n_cells, bool).at[jnp.where(valid, cells, n_cells)].set(
            True, mode="drop") | ~jnp.isfinite(time)
        first, length, offset, kind = (a.ravel() for a in jnp.meshgrid(
            jnp.arange(steps), jnp.asarray(_run_lengths(steps)), offsets, jnp.asarray(kinds),
            indexing="ij"))

        def moved(first, length, offset, kind, cell):
            return _moved(table, rank, first, length, offset, kind, cell, n_headings)

        def time_of(first, length, offset, kind):
            return arrival(lambda cell: moved(first, length, offset, kind, cell), visited)

        def all_held(first, length, offset, kind):
            return jnp.all(held[moved(first, length, offset, kind, cells)])

        # Runs that start past the last visited cell are flown too (static shapes) and
        # masked; runs that reach past it repeat shorter ones.
        times = jax.vmap(time_of)(first, length, offset, kind)
        allowed = (first < valid.sum()) & jax.vmap(all_held)(first, length, offset, kind)
        times = jnp.where(allowed, times, jnp.inf)
        best = jnp.argmin(times)
        changed = jax.vmap(lambda cell: moved(first[best], length[best], offset[best],
                                              kind[best], cell))(jnp.arange(n_cells))
        if not inherit:
            return changed
        _, entered, headings, count = _inheriting_flight(lambda cell: changed[cell], visited,
                                                         params)
        return changed.at[jnp.where(jnp.arange(entered.shape[0]) < count, entered,
                                    n_cells)].set(headings, mode="drop")

    def body(carry):
        table, time, trajectory, rounds, _ = carry
        changed = best_change(table, time, trajectory)
        # Judged by the changed table's own flight, so that a kept change is never slower
        # even where the candidates' batched flights differ from it in the last place.
        new_time, new_trajectory = _flight_time(changed, params)
        better = new_time < time * (1.0 - _RELATIVE_TOLERANCE)
        table = jnp.where(better, changed, table)
        time, trajectory = jax.tree.map(lambda new, old: jnp.where(better, new, old),
                                        (new_time, new_trajectory), (time, trajectory))
        return table, time, trajectory, rounds + better, better

    def more(carry):
        *_, rounds, improved = carry
        return improved & (rounds < max_rounds)

    start_time, trajectory = _flight_time(table, params)
    carry = (table, start_time, trajectory, jnp.int32(0), jnp.bool_(max_rounds > 0))
    table, time, _, rounds, _ = jax.lax.while_loop(more, body, carry)
    return TablePolish(table, start_time, time, rounds)


@functools.partial(jax.jit, static_argnames=("max_offset", "max_rounds", "held_only", "kinds",
                                             "inherit"))
def _polish_tables(tables: Array, params: EnvParams, max_offset: int, max_rounds: int,
                   held_only: bool, kinds: tuple, inherit: bool):
    one = functools.partial(_polish_one, params=params, max_offset=max_offset,
                            max_rounds=max_rounds, held_only=held_only, kinds=kinds,
                            inherit=inherit)
    flat = tables.reshape(-1, tables.shape[-1])
    # One table after another: each stops after its own rounds, where under vmap every
    # table would run as many rounds as the slowest (2.8x the time on linear-I, measured
    # with turns and bumps); a round's thousands of flights are batch enough. The reported
    # times are flown again batched, as evaluations fly them, so that they agree to the bit
    # (XLA's batched and unbatched flights of a table can differ in the last place).
    out = jax.lax.map(one, flat)
    batched_arrival = jax.vmap(lambda table: _flight_time(table, params)[0])
    out = out._replace(time_before=batched_arrival(flat), time_after=batched_arrival(out.table))
    return jax.tree.map(lambda a: a.reshape(tables.shape[:-1] + a.shape[1:]), out)


def _flight_steps(params: EnvParams, slowest_steps: int | None) -> EnvParams:
    """The environment with its episode limit cut to the slowest arriving path's steps plus
    ``_SPARE_STEPS`` (unchanged where none arrives). A change is kept only if it arrives
    sooner than its seed's path, so an arriving seed sees every change it could keep; a seed
    whose path does not arrive sees only changes that arrive within the cut limit."""
    if slowest_steps is None:
        return params
    return dataclasses.replace(params, max_steps=min(params.max_steps,
                                                     slowest_steps + _SPARE_STEPS))


def polish_table(table, params: EnvParams, max_offset: int = 2, max_rounds: int = 500,
                 max_steps: int | None = None, moves=MOVES,
                 inherit: bool = True) -> TablePolish:
    """Polishes heading tables by coordinate descent with exact flights (``polish``'s core).

    Unlike ``polish``, every heading may be tried (a bare table needs no network row to
    take it from).

    Args:
        table: (..., n_cells) integer heading index of every cell; leading axes are batched.
        params: the environment (``check_polishable``).
        max_offset: the runs of visited cells are turned by 1 to this many headings, either
            way.
        max_rounds: stop after this many kept changes.
        max_steps: the flights' episode limit (default ``params.max_steps``); a change whose
            flight takes longer is not seen.
        moves: the kinds of move a round tries, any of ``MOVES`` (see the module).
        inherit: cells a moved path enters for the first time take the heading of the step
            before (see the module); else they keep the table's.

    Returns:
        A ``TablePolish`` with the batch axes of ``table``.

    Raises:
        ValueError, TypeError: see ``check_polishable``; a table whose last axis is not
            ``n_cells`` or whose entries are not heading indices; bad settings.
    """
    check_polishable(params)
    kinds = _check_settings(max_offset, max_rounds, params.n_headings, moves, inherit)
    table = np.asarray(table)
    if not np.issubdtype(table.dtype, np.integer):
        raise ValueError(f"table must hold integer heading indices, got dtype {table.dtype}")
    if table.ndim < 1 or table.shape[-1] != params.n_cells or table.size == 0:
        raise ValueError(f"table must have n_cells = {params.n_cells} entries along its last "
                         f"axis, got shape {table.shape}")
    if table.min() < 0 or table.max() >= params.n_headings:
        raise ValueError(f"table must hold heading indices in [0, {params.n_headings}), got "
                         f"{table.dtype} values in [{table.min()}, {table.max()}]")
    if max_steps is not None:
        _checks.integer_at_least("max_steps", max_steps, 1)
        params = dataclasses.replace(params, max_steps=min(params.max_steps, max_steps))
    return _polish_tables(jnp.asarray(table, jnp.int32), params, max_offset, max_rounds,
                          held_only=False, kinds=kinds, inherit=bool(inherit))


def greedy_table(actor, variables, params: EnvParams, rule: str = "mode") -> Array:
    """(batch..., n_cells) the greedy heading of every cell of an actor's variables (any
    leading batch axes)."""
    def one(v):
        return policy_head.greedy(actor.apply(v, jnp.arange(params.n_cells)), params, rule)

    for _ in range(networks.batch_ndim(variables)):
        one = jax.vmap(one)
    return one(variables)


def _with_cells_cloned(variables, source: Array):
    """The variables with every cell c's table row taken from cell ``source[c]``: the
    network then computes for c exactly what it computes for ``source[c]``. (A result's
    rows are settled: deferred row Adam keeps its per-row moments in the optimiser state,
    not in the variables.)"""
    return networks.with_table(variables, jnp.take(networks.table(variables), source, axis=0))


@jax.jit
def _donor_sources(trained: Array, polished: Array) -> Array:
    """For each cell: itself where its heading is unchanged, else a cell whose trained
    heading is the polished one (the first such cell)."""
    holders = jax.vmap(lambda h: jnp.argmax(trained == h))(polished)
    return jnp.where(trained == polished, jnp.arange(trained.shape[0]), holders)


def polish(result, policy: str = "final", max_offset: int = 2, max_rounds: int = 500,
           moves=MOVES, inherit: bool = True) -> Polished:
    """Polishes a trained cell policy's greedy path by exact flights (see the module).

    Args:
        result: a ``TrainResult`` of a deterministic environment with discrete headings that
            observes the cell.
        policy: ``"final"`` (the run's ``params``) or ``"best"`` (its kept ``best_params``).
        max_offset: each round turns runs of the cells the greedy path visits by 1 to this
            many headings either way (default 2: 12 degrees of 60 headings). Only headings
            that some cell of the trained table holds are tried: a changed cell takes such a
            cell's row.
        max_rounds: stop after this many kept changes (default 500).
        moves: the kinds of move a round tries, any of ``MOVES`` (default all three: see
            the module).
        inherit: cells a moved path enters for the first time take the heading of the step
            before (default); else they keep the trained policy's.

    Returns:
        A ``Polished``: the result with that policy replaced, the tables, and the greedy
        arrival times before and after (in the training environment; ``apnjax.evaluate``
        re-flies them finer). A seed whose greedy path does not arrive is searched with
        flights no longer than the slowest arriving seed's steps plus 16 (``max_steps``
        where none arrives).

    Raises:
        TypeError: ``result`` is not a ``TrainResult``; a non-integer ``max_offset`` or
            ``max_rounds``; a non-bool ``inherit``.
        ValueError: see ``check_polishable``; an unknown ``policy``; bad ``max_offset``,
            ``max_rounds`` or ``moves``.
    """
    if not isinstance(result, training.TrainResult):
        raise TypeError(f"result must be a TrainResult, got {type(result).__name__}")
    _checks.one_of("policy", policy, training.POLICIES)
    cfg = result.config
    params = cfg.env
    check_polishable(params)
    kinds = _check_settings(max_offset, max_rounds, params.n_headings, moves, inherit)
    variables = result.policy_params(policy)
    actor = cell_batch.networks_for(cfg).actor
    trained = greedy_table(actor, variables, params, cfg.greedy)
    before = np.asarray(result.arrival_time if policy == "final" else result.state.best.time)
    arriving = np.isfinite(before)
    slowest = int(np.ceil(before[arriving].max() / params.dt)) if arriving.any() else None
    polished = _polish_tables(trained, _flight_steps(params, slowest), max_offset, max_rounds,
                              held_only=True, kinds=kinds, inherit=bool(inherit))
    flat_trained = trained.reshape(-1, params.n_cells)
    flat_polished = polished.table.reshape(-1, params.n_cells)
    sources = jax.vmap(_donor_sources)(flat_trained, flat_polished).reshape(trained.shape)
    clone = _with_cells_cloned
    for _ in range(networks.batch_ndim(variables)):
        clone = jax.vmap(clone)
    new_variables = clone(variables, sources)

    if policy == "final":
        greedy = evaluation.greedy_flights(new_variables, cfg)
        state = result.state._replace(actor=result.state.actor._replace(params=new_variables))
        result = result._replace(state=state, greedy=greedy)
    else:
        best = result.state.best._replace(params=new_variables, time=polished.time_after)
        result = result._replace(state=result.state._replace(best=best))
    return Polished(result=result, table=polished.table, time_before=polished.time_before,
                    time_after=polished.time_after, rounds=polished.rounds,
                    changed=(polished.table != trained).sum(axis=-1))


def polish_policies(result):
    """Polishes both policies of a run with ``polish`` at its defaults.

    The one call after training for a polished run:
    ``polish_policies(apnjax.train(config.fast(env), seeds=20))``.

    Args:
        result: a ``TrainResult``, as for ``polish``.

    Returns:
        The ``TrainResult`` with its final policy (``params``, ``greedy``) and its kept one
        (``best_params`` and its time) polished.

    Raises:
        TypeError, ValueError: as ``polish``, and ``ValueError`` for a result saved before
            training kept its best policy.
    """
    return polish(polish(result, policy="final").result, policy="best").result


__all__ = ["MOVES", "Polished", "TablePolish", "check_polishable", "greedy_table", "polish",
           "polish_policies", "polish_table"]
