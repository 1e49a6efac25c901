"""Where a paper-mode update's time goes: the whole update, the update without its optimiser
step, and the optimiser step alone (dense Adam, deferred rows, lazy rows, lazy rows with a
256-unit critic).

Chunks of updates run jitted and donated as in ``apnjax.train`` (20 seeds, linear-I, the
paper's networks, early training). Prints ms per update and, for the optimiser step, the
bytes XLA's cost analysis counts. A whole update's figure includes the settling of deferred
rows at the end of the chunk (once per ``--updates``; ``train``'s chunks are longer).

    python benchmarks/paper_profile.py [--seeds 20] [--updates 20]
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import numpy as np
from jax import lax

import apnjax
from apnjax import config, training
from apnjax.agents import cell_batch, optimiser, rollouts

_SEED = ("seed",)


def _config(**changes):
    return config.paper(apnjax.preset("linear-I"), **changes)


def whole_update(seeds: int, updates: int, skip_optimiser: bool = False, **changes) -> float:
    """ms per update of ``training._run_seeds`` (optionally with the optimiser step removed)."""
    cfg = _config(**changes)
    original = optimiser.optimise
    if skip_optimiser:
        optimiser.optimise = lambda nets, actor, critic, batch, cfg, axes: (actor, critic)
    jax.clear_caches()  # the jitted chunk must be traced again with (or without) the step
    try:
        mesh, keys = training._seed_keys(seeds, 0, None)
        runner = training._init_seeds(keys, cfg, mesh)
        runner, point, _ = training._run_seeds(runner, cfg, n_updates=updates, mesh=mesh)
        jax.block_until_ready(point)
        started = time.perf_counter()
        runner, point, _ = training._run_seeds(runner, cfg, n_updates=updates, mesh=mesh)
        jax.block_until_ready(point)
        return (time.perf_counter() - started) / updates * 1e3
    finally:
        optimiser.optimise = original
        jax.clear_caches()


def optimiser_step(seeds: int, updates: int, **changes) -> tuple[float, float]:
    """(ms per optimiser step, XLA bytes accessed per step) on one fixed batch."""
    cfg = _config(**changes)
    mesh, keys = training._seed_keys(seeds, 0, None)
    runner = training._init_seeds(keys, cfg, mesh)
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

    states = steps((runner.actor, runner.critic), batch)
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
    args = parser.parse_args()
    print(f"linear-I, paper networks, {args.seeds} seeds, {jax.devices()}")
    print("| what runs | ms / update | bytes / update |\n|---|---|---|")
    print(f"| whole update, dense | {whole_update(args.seeds, args.updates):.0f} | |")
    print(f"| whole update without the optimiser step | "
          f"{whole_update(args.seeds, args.updates, skip_optimiser=True):.0f} | |")
    for rows in ("deferred", "lazy"):
        print(f"| whole update, {rows} rows | "
              f"{whole_update(args.seeds, args.updates, row_updates=rows):.0f} | |")
    for label, changes in (("dense", {}), ("deferred rows", dict(row_updates="deferred")),
                           ("lazy rows", dict(row_updates="lazy")),
                           ("lazy rows, 256-unit critic",
                            dict(row_updates="lazy", critic_hidden=256))):
        ms, moved = optimiser_step(args.seeds, args.updates, **changes)
        print(f"| optimiser step alone, {label} | {ms:.0f} | {moved / 1e6:.0f} MB |")


if __name__ == "__main__":
    main()
