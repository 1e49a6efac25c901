"""Where a paper-mode update's time goes: the whole update, the update without its optimiser
step, and the optimiser step alone (dense Adam, deferred rows, lazy rows, lazy rows with a
256-unit critic).

Chunks of updates run jitted and donated as in ``apnjax.train`` (20 seeds, linear-I, the
paper's networks). Prints ms per update, live agent-steps per update and per second, and, for
the optimiser step, the bytes XLA's cost analysis counts. A whole update's figure includes the
settling of deferred rows at the end of the chunk (once per ``--updates``; ``train``'s chunks
are longer). By default the networks are fresh (early training: episodes of ~14 steps that
leave the domain); ``--from RESULT`` starts every seed from a saved paper-mode result's state
instead (its seeds repeated to ``--seeds``), e.g. a run that has learnt to arrive, whose
episodes and visited cells are those of late training.

    python benchmarks/paper_profile.py [--seeds 20] [--updates 20] [--from RESULT.apnjax]
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import numpy as np
from jax import lax

import apnjax
from apnjax import config, storage, training
from apnjax.agents import cell_batch, optimiser, rollouts

_SEED = ("seed",)


def _config(start=None, **changes):
    if start is not None:
        return config.replace(start.config, **changes)
    return config.paper(apnjax.preset("linear-I"), **changes)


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
                 **changes) -> tuple[float, float]:
    """(ms per update, live agent-steps per update) of ``training._run_seeds`` (optionally
    with the optimiser step removed; the batch is then dead code, so what remains is the
    rollout and the chunk's settling)."""
    cfg = _config(start, **changes)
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


def optimiser_step(seeds: int, updates: int, start=None, **changes) -> tuple[float, float]:
    """(ms per optimiser step, XLA bytes accessed per step) on one fixed batch."""
    cfg = _config(start, **changes)
    _, runner = _runner(cfg, seeds, start)
    nets = cell_batch.networks_for(cfg)

    def batch_of(r):
        episodes = rollouts.collect_episodes(r.key, nets.actor, r.actor.params, cfg, _SEED)
        return rollouts.monte_carlo_batch(episodes, nets.critic, r.critic.params, cfg, _SEED)

    batch = jax.jit(jax.vmap(batch_of, axis_name="seed"))(runner)

    @functools.partial(jax.jit, donate_argnums=0)
    def steps(states, batch):
        def one(states, _):
            step = jax.vmap(lambda a, c, b: optimiser.optimise(nets, a, c, b, cfg, _SEED),
                            axis_name="seed")
            return step(*states, batch), None
        return lax.scan(one, states, None, length=updates)[0]

    states = (runner.actor, runner.critic)
    for _ in range(2):  # as in whole_update: a state built on the host compiles twice
        states = steps(states, batch)
    jax.block_until_ready(states)
    started = time.perf_counter()
    states = steps(states, batch)
    jax.block_until_ready(states)
    seconds = (time.perf_counter() - started) / updates
    cost = steps.lower(states, batch).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return seconds * 1e3, float(cost.get("bytes accessed", np.nan)) / updates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--from", dest="start", default=None, metavar="RESULT",
                        help="start from this saved paper-mode result (apnjax.storage.save)")
    parser.add_argument("--row-chunks", type=int, nargs="+", default=[],
                        help="also time the whole update (the recipe's rows) at these row_chunk")
    args = parser.parse_args()
    start = None if args.start is None else storage.load(args.start)
    where = "fresh networks" if start is None else f"from {args.start}"
    print(f"paper networks, {args.seeds} seeds, {where}, {jax.devices()}")
    print("| what runs | ms / update | live steps / update | live steps / s | bytes / update |")
    print("|---|---|---|---|---|")

    def row(label, ms, live=None, moved=None):
        steps = ["", ""] if live is None else [f"{live:,.0f}", f"{live / ms * 1e3:,.0f}"]
        print(" | ".join(["", label, f"{ms:.0f}", *steps,
                          "" if moved is None else f"{moved / 1e6:.0f} MB", ""]).strip())

    run = functools.partial(whole_update, args.seeds, args.updates, start=start)
    # A saved state has its own optimiser's layout: from one, only its row updates run.
    row_modes = ("dense", "deferred", "lazy") if start is None else (
        start.config.algorithm.row_updates,)
    row("whole update without the optimiser step", *run(skip_optimiser=True))
    for rows in row_modes:
        row(f"whole update, {rows} rows", *run(row_updates=rows))
    for chunk in args.row_chunks:
        row(f"whole update, row_chunk {chunk}", *run(row_chunk=chunk))
    cases = [(f"{rows} rows", dict(row_updates=rows)) for rows in row_modes]
    if start is None:
        cases.append(("lazy rows, 256-unit critic", dict(row_updates="lazy", critic_hidden=256)))
    for label, changes in cases:
        ms, moved = optimiser_step(args.seeds, args.updates, start=start, **changes)
        row(f"optimiser step alone, {label}", ms, moved=moved)


if __name__ == "__main__":
    main()
