"""Where an update's time goes with the paper's networks: the whole update, the update without
its optimiser step, and the optimiser step alone (dense Adam, deferred rows, lazy rows, lazy
rows with a 256-unit critic), for the paper recipe or (``--recipe fast``) the fast recipe.

Chunks of updates run jitted and donated as in ``apnjax.train`` (20 seeds, linear-I, the
paper's networks). Prints ms per update, live agent-steps per update and per second, and, for
the optimiser step (all seeds vmapped together), the bytes XLA's cost analysis counts. A whole
update's figure includes the settling of deferred rows at the end of the chunk (once per
``--updates``; ``train``'s chunks are longer). By default the networks are fresh (early
training: episodes of ~14 steps that leave the domain); ``--from RESULT`` starts every seed
from a saved paper-mode result's state instead (its seeds repeated to ``--seeds``), e.g. a run
that has learnt to arrive, whose episodes and visited cells are those of late training.

    python benchmarks/paper_profile.py [--seeds 20] [--updates 20] [--from RESULT.apnjax]
    python benchmarks/paper_profile.py --recipe fast --roofline   # issue 13, section 1
    python benchmarks/paper_profile.py --recipe fast --rows lazy --seed-optimisers vmap loop

``--roofline`` adds the memory bound: the machine's streaming bandwidth (a jitted
``x * a + b`` over a 512 MB array, best of five), the distinct cells a batch visits per seed,
and the least time any Adam on those table rows can take: each visited row of both tables,
with its two moments, read and written once per epoch (6 x 4 bytes x width), at that bandwidth
(an upper estimate of the least where a seed's rows stay cached from one epoch to the next,
as they can since each seed runs its epochs together).
Set beside the update time a target of agent-steps/s allows, it says whether the target is
within the memory's reach. The batch it counts is the first of fresh networks; ``--phases``
follows one run instead and prints, at the given updates, the distinct cells of the next
batch, the optimiser step on it (run the way ``train`` runs it: seed after seed for the paper
networks) and the same bound, since the cells a batch visits change by ten times as a
policy learns:

    python benchmarks/paper_profile.py --recipe fast --phases 0 10 30 100 200 400 800
"""

from __future__ import annotations

import argparse
import functools
import time
from typing import NamedTuple

import jax
import numpy as np
from jax import lax

import apnjax
from apnjax import config, storage, training
from apnjax.agents import cell_batch, networks, optimiser
from apnjax.agents.hyperparameters import ROW_UPDATES

_SEED = ("seed",)


RECIPES = tuple(config.RECIPES)
# The paper's networks: actor 250-50, a critic of one hidden unit per cell.
PAPER_NETWORKS = dict(actor_hidden=(250, 50), critic_hidden=None)


def _config(start=None, recipe: str = "paper", **changes):
    if start is not None:
        return config.replace(start.config, **changes)
    return config.recipe(recipe, apnjax.preset("linear-I"), **{**PAPER_NETWORKS, **changes})


def _runner(cfg, seeds: int, start=None):
    """(mesh, runner): fresh seeds, or ``start``'s state with its seeds repeated."""
    mesh, keys = training._seed_keys(seeds, 0, None)
    if start is None:
        return mesh, training._init_seeds(keys, cfg, mesh)
    state = start.state
    picks = np.arange(seeds) % state.update.shape[0]
    tiled = jax.tree.map(lambda x: jax.numpy.asarray(np.asarray(x)[picks]),
                         state._replace(key=None))
    return mesh, tiled._replace(key=keys)


def whole_update(seeds: int, updates: int, skip_optimiser: bool = False, start=None,
                 recipe: str = "paper", **changes) -> tuple[float, float]:
    """(ms per update, live agent-steps per update) of ``training._run_seeds`` (optionally
    with the optimiser step removed; the batch is then dead code, so what remains is the
    rollout and the chunk's settling)."""
    cfg = _config(start, recipe, **changes)
    original = optimiser.optimise
    if skip_optimiser:
        optimiser.optimise = lambda nets, actor, critic, batch, cfg, axes: (actor, critic)
    jax.clear_caches()  # the jitted chunk must be traced again with (or without) the step
    try:
        mesh, runner = _runner(cfg, seeds, start)
        # Two warm-up chunks: a state built on the host (--from) compiles once more than
        # train's, whose first chunk gets _init_seeds' output.
        for _ in range(2):
            runner, point, _ = training._run_seeds(runner, cfg, n_updates=updates, mesh=mesh)
        jax.block_until_ready(point)
        live = np.asarray(runner.agent_steps).sum()
        started = time.perf_counter()
        runner, point, _ = training._run_seeds(runner, cfg, n_updates=updates, mesh=mesh)
        jax.block_until_ready(point)
        seconds = time.perf_counter() - started
        live = (np.asarray(runner.agent_steps).sum() - live) / updates
        return seconds / updates * 1e3, float(live)
    finally:
        optimiser.optimise = original
        jax.clear_caches()


class OptimiserStep(NamedTuple):
    """The optimiser's share of an update on one fixed batch (all of an update's epochs)."""

    ms: float  # per update
    bytes_accessed: float  # XLA's cost analysis, per update
    distinct_cells: float  # cells the batch visits, mean over the seeds
    table_widths: tuple[int, int]  # floats in a row of the actor's and the critic's table
    epochs: int


def optimiser_step(seeds: int, updates: int, start=None, recipe: str = "paper",
                   **changes) -> OptimiserStep:
    """The optimiser steps of an update (``epochs`` of them) timed on one fixed batch, all
    seeds vmapped together."""
    cfg = _config(start, recipe, **changes)
    _, runner = _runner(cfg, seeds, start)
    return _time_optimiser(cfg, runner, updates, seed_after_seed=False)


def _time_optimiser(cfg, runner, updates: int, seed_after_seed: bool) -> OptimiserStep:
    """``updates`` updates' optimiser steps on the batch that ``runner`` collects next, the
    seeds vmapped (``optimiser.optimise``) or one after another
    (``optimiser.optimise_seed_after_seed``, as ``train`` runs wide tables); ``runner`` is
    left as it was."""
    batch = jax.jit(jax.vmap(lambda r: training._collect(r, cfg, _SEED)[1],
                             axis_name="seed"))(runner)
    # The update's epochs as train runs them: on one seed (vmapped), or seed after seed with
    # each seed's epochs together (the loop).
    def epochs_of(actor, critic, batch):
        if seed_after_seed:
            return optimiser.optimise_seed_after_seed(cell_batch.networks_for(cfg), actor,
                                                      critic, batch, cfg)
        return optimiser.epochs(cell_batch.networks_for(cfg), actor, critic, batch, cfg, _SEED)

    @functools.partial(jax.jit, donate_argnums=0)
    def steps(states, batch):
        def one(states, _):
            if seed_after_seed:
                return epochs_of(*states, batch), None
            return jax.vmap(epochs_of, axis_name="seed")(*states, batch), None
        return lax.scan(one, states, None, length=updates)[0]

    states = jax.tree.map(lambda x: x.copy(), (runner.actor, runner.critic))
    for _ in range(2):  # as in whole_update: a state built on the host compiles twice
        states = steps(states, batch)
    jax.block_until_ready(states)
    started = time.perf_counter()
    states = steps(states, batch)
    jax.block_until_ready(states)
    seconds = (time.perf_counter() - started) / updates
    cost = steps.lower(states, batch).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    widths = tuple(int(networks.table(s.params).shape[-1]) for s in states)
    return OptimiserStep(seconds * 1e3, float(cost.get("bytes accessed", np.nan)) / updates,
                         float(np.mean(np.asarray(batch.n_unique))), widths,
                         cfg.algorithm.epochs)


def phases(seeds: int, at_updates, recipe: str = "paper", updates: int = 5, **changes):
    """Yields, at each of ``at_updates`` (increasing) of one run from fresh networks,
    (update, the ``OptimiserStep`` of the next batch, run the way ``train`` runs it): how the
    optimiser's cost follows the distinct cells a policy visits as it learns."""
    if list(at_updates) != sorted(at_updates) or min(at_updates, default=0) < 0:
        raise ValueError(f"at_updates must be non-negative and increasing, got {at_updates}")
    cfg = _config(None, recipe, **changes)
    mesh, runner = _runner(cfg, seeds)
    loop = training._seed_after_seed(runner, cfg, mesh)
    done = 0
    for update in at_updates:
        if update > done:
            runner, point, _ = training._run_seeds(runner, cfg, n_updates=update - done,
                                                   mesh=mesh)
            jax.block_until_ready(point)
            done = update
        step = _time_optimiser(cfg, runner, updates, seed_after_seed=loop)
        yield done, step


def stream_bandwidth(megabytes: int = 512, repeats: int = 5) -> float:
    """Bytes per second of a jitted ``x * a + b`` over a float32 array (read once, written
    once), best of ``repeats``: what the memory streams when nothing else is in the way."""
    x = jax.numpy.ones(megabytes * 2**20 // 4, jax.numpy.float32)
    axpb = jax.jit(lambda x: x * 1.0001 + 0.5)
    jax.block_until_ready(axpb(x))
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        jax.block_until_ready(axpb(x))
        best = min(best, time.perf_counter() - started)
    return 2 * x.nbytes / best


def adam_bytes(seeds: int, step: OptimiserStep) -> float:
    """What an update's Adam streams if nothing stays cached between epochs: every visited row
    of both tables, and its two moments, read and written once per epoch."""
    return seeds * step.distinct_cells * sum(step.table_widths) * 4 * 6 * step.epochs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="paper", choices=RECIPES,
                        help="the recipe run with the paper's networks")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--from", dest="start", default=None, metavar="RESULT",
                        help="start from this saved result (apnjax.storage.save) of the recipe")
    parser.add_argument("--rows", nargs="+", default=None, choices=ROW_UPDATES,
                        help="row updates to time (default: all three; fast: lazy, deferred)")
    parser.add_argument("--row-chunks", type=int, nargs="+", default=[],
                        help="also time the whole update (the recipe's rows) at these row_chunk")
    parser.add_argument("--seed-optimisers", nargs="+", default=[],
                        choices=config.SEED_OPTIMISERS,
                        help="also time the whole update (the recipe's rows) with these "
                        "seed_optimiser settings (TrainConfig.seed_optimiser)")
    parser.add_argument("--phases", type=int, nargs="+", default=[], metavar="UPDATE",
                        help="instead of the tables: along one run of the recipe, the "
                        "distinct cells and the optimiser step at these updates, beside "
                        "the Adam bound (e.g. 0 10 30 100 200 400 800); each point times "
                        "5 updates' optimiser steps on its batch (--updates does not apply)")
    parser.add_argument("--roofline", action="store_true",
                        help="also print the memory bound of the recipe's own row updates")
    parser.add_argument("--target", type=float, default=300_000,
                        help="live agent-steps/s to set beside the bound (--roofline)")
    args = parser.parse_args()
    if args.phases:
        _print_phases(args)
        return
    start = None if args.start is None else storage.load(args.start)
    where = "fresh networks" if start is None else f"from {args.start}"
    print(f"{args.recipe} recipe, paper networks, {args.seeds} seeds, {where}, {jax.devices()}")
    print("| what runs | ms / update | live steps / update | live steps / s | bytes / update |")
    print("|---|---|---|---|---|")

    def row(label, ms, live=None, moved=None):
        steps = ["", ""] if live is None else [f"{live:,.0f}", f"{live / ms * 1e3:,.0f}"]
        print(" | ".join(["", label, f"{ms:.0f}", *steps,
                          "" if moved is None else f"{moved / 1e6:.0f} MB", ""]).strip())

    run = functools.partial(whole_update, args.seeds, args.updates, start=start,
                            recipe=args.recipe)
    step = functools.partial(optimiser_step, args.seeds, args.updates, start=start,
                             recipe=args.recipe)
    own_rows = _config(start, args.recipe).algorithm.row_updates
    # A saved state has its own optimiser's layout: from one, only its row updates run.
    if start is not None:
        row_modes = (own_rows,)
    elif args.rows is not None:
        row_modes = tuple(args.rows)
    else:  # dense Adam moves every row of 20 paper tables: minutes for the fast recipe
        row_modes = ROW_UPDATES if args.recipe == "paper" else ("lazy", "deferred")
    row("whole update without the optimiser step", *run(skip_optimiser=True))
    whole = {}
    for rows in row_modes:
        whole[rows] = run(row_updates=rows)
        row(f"whole update, {rows} rows", *whole[rows])
    for chunk in args.row_chunks:
        row(f"whole update, row_chunk {chunk}", *run(row_chunk=chunk))
    for mode in args.seed_optimisers:
        row(f"whole update, seed_optimiser {mode}", *run(seed_optimiser=mode))
    cases = [(f"{rows} rows", dict(row_updates=rows)) for rows in row_modes]
    if start is None:
        cases.append(("lazy rows, 256-unit critic", dict(row_updates="lazy", critic_hidden=256)))
    steps = {}
    for label, changes in cases:
        steps[label] = step(**changes)
        row(f"optimiser step alone, {label}", steps[label].ms, moved=steps[label].bytes_accessed)
    if args.roofline:
        _roofline(args, own_rows, whole.get(own_rows) or run(row_updates=own_rows),
                  steps.get(f"{own_rows} rows") or step(row_updates=own_rows))


def _print_phases(args) -> None:
    """The optimiser step and the Adam bound along one run (``--phases``)."""
    bandwidth = stream_bandwidth()
    print(f"{args.recipe} recipe, paper networks, {args.seeds} seeds, one run from fresh "
          f"networks, {jax.devices()}; streaming bandwidth {bandwidth / 1e9:.1f} GB/s")
    print("| update | distinct cells a batch, per seed | optimiser step, ms / update | "
          "Adam traffic at once per epoch, MB / update | its bound at that bandwidth, ms |")
    print("|---|---|---|---|---|")
    for update, step in phases(args.seeds, args.phases, args.recipe):
        traffic = adam_bytes(args.seeds, step)
        print(f"| {update} | {step.distinct_cells:,.0f} | {step.ms:.0f} | {traffic / 1e6:,.0f} | "
              f"{traffic / bandwidth * 1e3:.0f} |", flush=True)


def _roofline(args, rows: str, whole: tuple[float, float], step: OptimiserStep) -> None:
    """Prints the memory bound of the recipe's own row updates beside the target's budget."""
    bandwidth = stream_bandwidth()
    traffic = adam_bytes(args.seeds, step)
    bound_ms = traffic / bandwidth * 1e3
    whole_ms, live = whole
    budget_ms = live / args.target * 1e3
    actor_width, critic_width = step.table_widths
    print(f"\nroofline ({rows} rows): streaming bandwidth {bandwidth / 1e9:.1f} GB/s (jitted "
          f"x * a + b over 512 MB, best of 5)")
    print(f"distinct cells a batch visits: {step.distinct_cells:,.0f} per seed; table rows of "
          f"{actor_width} (actor) + {critic_width} (critic) floats, {step.epochs} epoch(s)")
    print(f"Adam traffic at once per epoch: {traffic / 1e6:,.0f} MB per update -> "
          f"{bound_ms:.0f} ms at that bandwidth; the optimiser step takes {step.ms:.0f} ms "
          f"({traffic / (step.ms * 1e-3) / 1e9:.1f} GB/s of that traffic)")
    print(f"the target {args.target:,.0f} live steps/s at {live:,.0f} live steps per update "
          f"leaves {budget_ms:.0f} ms per update; the whole update takes {whole_ms:.0f} ms; "
          f"the Adam bound alone is {bound_ms / budget_ms:.2f}x the budget")


if __name__ == "__main__":
    main()
