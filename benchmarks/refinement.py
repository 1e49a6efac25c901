"""Coarse-to-fine chains: does the gap shrink as step and cells are refined together?

Trains a preset's environment at h = h_preset * coarsest from scratch (fast recipe), then
refines it ``levels - 1`` times by a factor of 2 with ``apnjax.refine``; prints, for every
level, the seeds whose greedy path (re-flown at 16x the substeps) reaches the ball, the
median / best gap to the ball optimum of that level, for the final policies and for the best
ones each run kept (``TrainResult.best_params``), the whole-step floor and the seconds.

    python benchmarks/refinement.py --preset shear-II --coarsest 2 --levels 3
    python benchmarks/refinement.py --preset linear-I --coarsest 1 --levels 2 --per-time
    python benchmarks/refinement.py --coarsest 1 --levels 2 --from best \
        --fine actor_lr=1e-3 critic_lr=1e-3 gae_lambda=1.0

``--cells-first`` starts instead with the finest cells at the coarsest step: the first level
trains at h_preset * coarsest with cells ``2^(levels-1)`` times finer, and each refinement then
halves only the step (``apnjax.refine(..., cells=False)``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

import apnjax
from apnjax import config
from apnjax.optimal.gap import whole_step_floor
from apnjax.optimal.reference import optimal_reference
from apnjax.refinement import refine, scaled_env


def _level_env(name: str, coarsest: float, cell_factor: int, per_time: bool):
    env = scaled_env(apnjax.preset(name).env, coarsest, cell_factor)
    return dataclasses.replace(env, charge_partial_step=per_time)


def _gaps(result, optimum: float, policy: str) -> np.ndarray:
    times = np.asarray(apnjax.evaluate(result, policy=policy).reflown_time, dtype=float)
    return (times - optimum) / optimum


def _row(result, seconds: float) -> str:
    env = result.config.env
    optimum = optimal_reference(env).time
    cells = []
    for policy in ("final", "best"):
        gaps = _gaps(result, optimum, policy)
        arrived = gaps[np.isfinite(gaps)]
        median = f"{100 * np.median(gaps):+.2f}%" if arrived.size > gaps.size / 2 else "-"
        best = f"{100 * arrived.min():+.2f}%" if arrived.size else "-"
        cells += [f"{arrived.size}/{gaps.size}", median, best]
    floor = whole_step_floor(optimum, env.dt)
    nx, ny = env.resolution
    return (f"| h = {float(env.dt):g} | {nx} x {ny} | {' | '.join(cells)} "
            f"| {100 * floor:+.2f}% | {seconds:.0f} |")


def _change(text: str) -> tuple[str, float | int]:
    """``"name=value"`` -> (name, the value as an int where it is one, else a float)."""
    name, _, value = text.partition("=")
    if not value:
        raise SystemExit(f"--fine takes NAME=VALUE, got {text!r}")
    return name, int(value) if value.lstrip("-").isdigit() else float(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="shear-II")
    parser.add_argument("--coarsest", type=float, default=2.0, help="h / h_preset of level 1")
    parser.add_argument("--levels", type=int, default=3)
    parser.add_argument("--updates", type=int, default=800, help="updates per level")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--per-time", action="store_true", help="charge_partial_step=True")
    parser.add_argument("--cells-first", action="store_true")
    parser.add_argument("--greedy", default=None, choices=config.GREEDY_RULES,
                        help="how the greedy policy reads a cell's heading (TrainConfig.greedy;"
                        " default: the recipe's)")
    parser.add_argument("--from", dest="policy", default="final", choices=("final", "best"),
                        help="the coarse actor each finer level starts from (refine's policy)")
    parser.add_argument("--fine", nargs="*", default=[], metavar="NAME=VALUE",
                        help="changes to every finer level's config, e.g. actor_lr=1e-3")
    args = parser.parse_args()
    fine_changes = dict(_change(text) for text in args.fine)

    cell_factor = 2 ** (args.levels - 1) if args.cells_first else 1
    env = _level_env(args.preset, args.coarsest, cell_factor, args.per_time)
    cfg = config.fast(env, n_updates=args.updates, curve_every=math.gcd(args.updates, 20),
                      **({"greedy": args.greedy} if args.greedy else {}))
    print(f"{args.preset}, {args.seeds} seeds, {args.updates} updates a level, "
          f"{'per-time' if args.per_time else 'whole-step'} reward"
          f"{', cells first' if args.cells_first else ''}, greedy {cfg.greedy!r}, finer "
          f"levels from the {args.policy} actor"
          f"{', with ' + ', '.join(args.fine) if args.fine else ''}")
    print("| level | cells | final: reaching | final: median gap | final: best seed "
          "| kept: reaching | kept: median gap | kept: best seed | floor | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    started = time.perf_counter()
    result = apnjax.train(cfg, seeds=args.seeds, progress=False)
    print(_row(result, time.perf_counter() - started), flush=True)
    for _ in range(args.levels - 1):
        started = time.perf_counter()
        result = refine(result, 2, cells=not args.cells_first, progress=False,
                        policy=args.policy, **fine_changes)
        print(_row(result, time.perf_counter() - started), flush=True)


if __name__ == "__main__":
    main()
