"""Speed of the whole training loop (rollout + update) and how it grows with seeds and grid.

For each configuration, in a fresh process (so that peak memory is its own): one short
``apnjax.train`` call compiles, a second one runs for ``--seconds`` and gives the live
agent-steps/s (steps of episodes that were still running), updates/s and the live fraction
from its curve points; compile time is the first call less one steady chunk. Memory: the
training state (parameters, both Adam states, keys, env pool) from ``jax.eval_shape`` and
the process's peak resident memory. The rates are those of early training (short random
episodes in paper mode), on linear-I (k = 0.6, 53 x 53 cells, dt = 0.1).

    python benchmarks/throughput.py                    # seeds 1/20/100, both modes, ~10 min
    python benchmarks/throughput.py --tables seeds grid  # seeds 1..100, grids 53^2..212^2
    python benchmarks/throughput.py --json out.json    # also write every row as JSON
    python benchmarks/throughput.py --tables seeds --updates 40  # every seed count over the
                                                       # same first 40 updates
    python benchmarks/throughput.py --tables seeds --critics paper --updates 800  # the paper
                                                       # networks over a whole run, ~30 min
    python benchmarks/throughput.py --tables seeds --critics paper --updates 800 \
        --seeds-at-once 100                            # the same, every seed count at once

"Paper networks": actor 250-50, critic with one hidden unit per cell (the paper's); the
"256" rows run the fast recipe's own networks (actor of one 64-unit layer, critic of 256
units; before 2026-12-21 the actor was 250-50). Where a configuration's state would not fit in
memory it is reported, not run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import time

import jax
import numpy as np

from apnjax import config, make_train, preset, sharding, training
from apnjax.training import train

_MEMORY_SHARE = 0.6  # of physical memory: the most a state may take to be run
CRITICS = ("paper", "256")  # the paper's networks; the fast recipe's own (64 / 256)


def _config(mode: str, grid: int, critic: str, updates: int | None = None,
            seeds_at_once="auto") -> config.TrainConfig:
    env = dataclasses.replace(preset("linear-I").env, resolution=(grid, grid))
    if updates is not None or seeds_at_once != "auto":
        # A fixed training phase (the first ``updates`` updates), or the seeds' groups set.
        cfg = _config(mode, grid, critic)
        length = {} if updates is None else dict(n_updates=updates, curve_every=5)
        return dataclasses.replace(cfg, seeds_at_once=seeds_at_once, **length)
    # "paper": the paper's networks (actor 250-50, one critic unit per cell); otherwise the
    # fast recipe's own actor with a 256-unit critic.
    networks = (dict(critic_hidden=None, actor_hidden=(250, 50)) if critic == "paper"
                else dict(critic_hidden=256))
    # Chunks short enough for two curve points within --seconds, yet long enough that the
    # greedy evaluation at each chunk's end costs little.
    if mode == "paper":
        # The recipe's deferred rows settle the whole table at each chunk's end: 50 updates
        # (about 8 s at 20 seeds), so that one settling is shared by 50 updates.
        return config.paper(env, n_updates=100_000, curve_every=50, **networks)
    return config.fast(env, n_updates=100_000, curve_every=1 if critic == "paper" else 5,
                       **networks)


def state_bytes(cfg: config.TrainConfig, seeds: int) -> int:
    """Bytes of the training state of ``seeds`` seeds (traced, nothing allocated)."""
    state, _, _ = jax.eval_shape(make_train(cfg), jax.random.key(0))
    per_seed = sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(state)
                   if hasattr(leaf, "size"))
    return per_seed * seeds


def measure(mode: str, seeds: int, grid: int, critic: str, seconds: float,
            updates: int | None = None, seeds_at_once="auto") -> dict:
    """Runs one configuration in this process and returns its figures: for ``seconds`` of
    training, or (``updates`` given) over the first ``updates`` updates, the same phase of
    training for every seed count (a policy's speed changes as it learns).
    ``seeds_at_once``: ``TrainConfig.seeds_at_once``."""
    cfg = _config(mode, grid, critic, updates, seeds_at_once)
    groups = training._group_sizes(cfg, seeds, sharding.seed_mesh(seeds))
    started = time.perf_counter()
    train(cfg, seeds=seeds, progress=False, stop_after=cfg.curve_every)
    first_call = time.perf_counter() - started
    result = train(cfg, seeds=seeds, progress=False,
                   time_limit=seconds if updates is None else None)
    wall = np.asarray(result.wall_seconds)
    if len(wall) < 2:
        raise RuntimeError(f"one chunk took longer than --seconds {seconds}: raise it")
    steps = np.asarray(result.curves.agent_steps, np.float64).sum(axis=0)
    updates = np.asarray(result.curves.update)[0]
    elapsed = wall[-1] - wall[0]
    chunk = elapsed / (len(wall) - 1)
    live = np.asarray(result.state.agent_steps, np.float64).sum()
    simulated = np.asarray(result.state.simulated_steps, np.float64).sum()
    return dict(
        mode=mode, seeds=seeds, grid=grid, critic=critic, critic_width=cfg.critic_width,
        groups=groups,
        live_steps_per_s=(steps[-1] - steps[0]) / elapsed,
        updates_per_s=(updates[-1] - updates[0]) / elapsed,
        live_fraction=live / simulated, compile_s=max(first_call - chunk, 0.0),
        measured_s=elapsed, state_mb=state_bytes(cfg, seeds) / 2**20,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        mean_length=float(np.nanmean(np.asarray(result.curves.mean_length)[:, -1])),
    )


def run_row(mode: str, seeds: int, grid: int, critic: str, seconds: float,
            updates: int | None = None, seeds_at_once="auto") -> dict:
    """``measure`` in a fresh process, unless the state would not fit in memory."""
    needed = state_bytes(_config(mode, grid, critic), seeds)
    physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    row = dict(mode=mode, seeds=seeds, grid=grid, critic=critic, state_mb=needed / 2**20)
    if needed > _MEMORY_SHARE * physical:
        return {**row, "skipped": f"state {needed / 2**30:.1f} GiB > {_MEMORY_SHARE:.0%} of "
                                  f"{physical / 2**30:.0f} GiB"}
    spec = json.dumps(dict(mode=mode, seeds=seeds, grid=grid, critic=critic, seconds=seconds,
                           updates=updates, seeds_at_once=seeds_at_once))
    done = subprocess.run([sys.executable, __file__, "--row", spec], capture_output=True,
                          text=True)
    if done.returncode:
        # A child killed by a signal (the OOM killer, a kill) leaves no stderr: say so by its
        # exit status rather than lose the rows already measured.
        last = done.stderr.strip().splitlines()[-1:] or [f"exit status {done.returncode}"]
        return {**row, "skipped": f"failed: {last[0]}"}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _print_rows(title: str, rows: list[dict]) -> None:
    print(f"\n{title}")
    print(f"{'mode':5} {'seeds':>5} {'grid':>5} {'critic':>6} {'live steps/s':>12} "
          f"{'updates/s':>9} {'live':>5} {'compile s':>9} {'state MB':>9} {'peak RSS MB':>11} "
          f"groups")
    for r in rows:
        head = f"{r['mode']:5} {r['seeds']:5d} {r['grid']:4d}² {r['critic']:>6}"
        if "skipped" in r:
            print(f"{head} {'not run: ' + r['skipped']:>40} {r['state_mb']:9.0f}")
            continue
        print(f"{head} {r['live_steps_per_s']:12,.0f} {r['updates_per_s']:9.1f} "
              f"{r['live_fraction']:5.2f} {r['compile_s']:9.1f} {r['state_mb']:9.0f} "
              f"{r['peak_rss_mb']:11,.0f} {'+'.join(map(str, r['groups']))}")


def machine() -> dict:
    return dict(jax=jax.__version__, devices=[str(d) for d in jax.devices()],
                cpus=os.cpu_count(), processor=platform.processor() or platform.machine(),
                python=platform.python_version())


def _seeds_at_once(text: str):
    if text == "auto":
        return text
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"'auto' or an integer >= 1, got {text!r}")
    return int(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0,
                        help="measured wall-clock per configuration (after compiling)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 20, 100],
                        help="seed counts of the main table (the seeds table always runs 1, 5, "
                        "10, 20, 50 and 100; the grid table 1 and 20)")
    parser.add_argument("--tables", nargs="+", choices=("main", "seeds", "grid"),
                        default=["main"], help="main: --seeds in both modes; seeds: fast mode "
                        "over 1..100 seeds; grid: fast mode over 53^2..212^2 cells")
    parser.add_argument("--updates", type=int, default=None,
                        help="measure the first this many updates instead of --seconds: the "
                        "same phase of training for every seed count")
    parser.add_argument("--critics", nargs="+", choices=CRITICS,
                        default=list(CRITICS), help="the networks of the seeds table's rows")
    parser.add_argument("--seeds-at-once", type=_seeds_at_once, default="auto",
                        help="TrainConfig.seeds_at_once: 'auto' (default) or the seeds a group "
                        "runs together (the printed groups column shows the split)")
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    parser.add_argument("--row", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.row:  # one configuration, in the child process
        print(json.dumps(measure(**json.loads(args.row))))
        return

    info = machine()
    print(f"jax {info['jax']}, devices {info['devices']}, {info['cpus']} CPUs "
          f"({info['processor']}), Python {info['python']}")
    report = dict(machine=info)
    if "main" in args.tables:
        report["main"] = [run_row(mode, seeds, 53, critic, args.seconds, args.updates,
                                   args.seeds_at_once)
                          for mode, critic in (("paper", "paper"), ("fast", "paper"),
                                               ("fast", "256"))
                          for seeds in args.seeds]
        _print_rows("Whole training loop, linear-I, 53² cells", report["main"])
    if "seeds" in args.tables:
        report["seeds"] = [run_row("fast", seeds, 53, critic, args.seconds, args.updates,
                                   args.seeds_at_once)
                           for critic in args.critics for seeds in (1, 5, 10, 20, 50, 100)]
        _print_rows("Fast mode versus seeds", report["seeds"])
    if "grid" in args.tables:
        report["grid"] = [run_row("fast", seeds, grid, critic, args.seconds, args.updates,
                                   args.seeds_at_once)
                          for grid in (53, 106, 159, 212) for critic in CRITICS
                          for seeds in (1, 20)]
        _print_rows("Fast mode versus grid resolution", report["grid"])
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=1)


if __name__ == "__main__":
    main()
