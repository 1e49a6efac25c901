"""Continuous headings next to the paper's 60 (issue 14, section 4).

For each preset, the fast recipe (PPO, 800 updates, paper reward) trains twice on the same
seeds: with the 60 discrete headings (the batch summed per cell, lazy row updates) and with
continuous headings (``n_headings=None``: a Gaussian over the heading angle, the batch kept
sample by sample, dense Adam). Every final greedy path is flown again with 16x the substeps
and compared with the exact ball optimum. Prints one row per run: seeds whose re-flown path
arrives, the median and best gap, the whole-step floor and the wall-clock.

    python benchmarks/continuous_headings.py                      # linear-I and shear-II
    python benchmarks/continuous_headings.py --presets shear-II --seeds 8
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import apnjax
from apnjax import config
from apnjax.optimal.gap import whole_step_floor
from apnjax.optimal.reference import optimal_reference


def _row(preset: str, headings: str, result, optimum: float, seconds: float) -> str:
    times = np.asarray(apnjax.evaluate(result).reflown_time, dtype=float)
    gaps = np.sort(100 * (times[np.isfinite(times)] - optimum) / optimum)
    env = result.config.env
    floor = 100 * whole_step_floor(optimum, env.dt)
    median = f"{np.median(gaps):+.2f}%" if gaps.size else "-"
    best = f"{gaps[0]:+.2f}%" if gaps.size else "-"
    return (f"| {preset} | {headings} | {gaps.size}/{times.size} | {median} | {best} "
            f"| {floor:+.2f}% | {seconds:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["linear-I", "shear-II"])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=800)
    parser.add_argument("--only", choices=["discrete", "continuous"], default=None,
                        help="train one kind of heading only")
    args = parser.parse_args()
    print(f"fast recipe, {args.seeds} seeds x {args.updates} updates, paper reward; gaps of "
          "the greedy paths re-flown at 16x substeps to the exact ball optimum")
    print("| preset | headings | re-flown arrive | median gap | best | floor | s |")
    print("|---|---|---|---|---|---|---|")
    for name in args.presets:
        env = apnjax.preset(name).env
        optimum = optimal_reference(env).time
        kinds = {"60 discrete": env, "continuous": dataclasses.replace(env, n_headings=None)}
        for headings, kind_env in kinds.items():
            if args.only and not headings.endswith(args.only):
                continue
            cfg = config.fast(kind_env, n_updates=args.updates)
            started = time.perf_counter()
            result = apnjax.train(cfg, seeds=args.seeds, progress=False)
            print(_row(name, headings, result, optimum, time.perf_counter() - started),
                  flush=True)


if __name__ == "__main__":
    main()
