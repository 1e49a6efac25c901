"""Fast-recipe training on the alpha = 4 Gaussian random potentials, judged by flights.

For each preset: trains 20 seeds with the fast recipe (``config.fast``), flies every final
greedy action sequence again with 16x more substeps (``apnjax.evaluate``), and compares the
re-flown arrival times with the certified optimum (``apnjax.optimal.certified``). Prints the
seeds reaching in training and re-flown, the median re-flown time and its gap, the fastest
seed's gap (a learned time more than 0.5% below a certified optimum would be a defect of the
simulation), episodes and live agent-steps per second, and seconds.

    python benchmarks/train_grf.py [--presets grf4-I grf4-II] [--seeds 20] [--updates 800]
    python benchmarks/train_grf.py --speed-only   # episodes/s with substeps=1 vs resolved
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
import warnings

import jax
import numpy as np

import apnjax
from apnjax import config, env, optimal
from apnjax.evaluation import summarize


def _speed(name: str, seeds: int, updates: int) -> None:
    """Episodes/s and live agent-steps/s of a short run, unresolved (1 substep) vs resolved."""
    base = apnjax.preset(name).env
    warnings.simplefilter("ignore", env.UnresolvedFieldWarning)
    for substeps in (1, base.substeps):
        cfg = config.fast(dataclasses.replace(base, substeps=substeps), n_updates=updates,
                          curve_every=updates // 2)
        apnjax.train(cfg, seeds=seeds, progress=False, stop_after=cfg.curve_every)  # compiles
        result = apnjax.train(cfg, seeds=seeds, progress=False)
        summary = summarize(result)
        episodes = np.asarray(result.curves.episodes)[:, -1].sum()
        print(f"{name} substeps {substeps:>2}: {episodes / summary.seconds:8,.0f} episodes/s, "
              f"{summary.steps_per_second:10,.0f} live agent-steps/s ({seeds} seeds, "
              f"{updates} updates, {summary.seconds:.0f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["grf4-I", "grf4-II"])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=800)
    parser.add_argument("--exploring-starts", type=float, default=0.0)
    parser.add_argument("--speed-only", action="store_true")
    args = parser.parse_args()
    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs")
    if args.speed_only:
        for name in args.presets:
            _speed(name, args.seeds, 40)
        return
    print("| preset | reaching (training / re-flown) | median re-flown T | certified T* | gap | "
          "fastest seed's gap | episodes / seed | live agent-steps/s | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.presets:
        params = apnjax.preset(name).env
        best = optimal.certified(params.field, params.domain, params.start, params.target,
                                 radius=float(params.target_radius))
        cfg = config.fast(params, n_updates=args.updates, curve_every=20,
                          exploring_starts=args.exploring_starts)
        started = time.perf_counter()
        result = apnjax.train(cfg, seeds=args.seeds, progress=False)
        seconds = time.perf_counter() - started
        judged = apnjax.evaluate(result, reference=(best.time, best.path))
        reflown = np.asarray(judged.reflown_time, dtype=np.float64)
        arrived = reflown[np.isfinite(reflown)]
        median = float(np.median(reflown))
        gap = f"{100 * (median / best.time - 1):+.1f}%" if np.isfinite(median) else "-"
        fastest = f"{100 * (arrived.min() / best.time - 1):+.1f}%" if arrived.size else "-"
        mark = "" if best.converged else " (not converged)"
        summary = summarize(result)
        print(f"| {name} | {int(np.sum(np.asarray(judged.reached)))}/{args.seeds} / "
              f"{arrived.size}/{args.seeds} | {median:.3f} | {best.time:.3f}{mark} | {gap} | "
              f"{fastest} | {summary.episodes:,.0f} | {summary.steps_per_second:,.0f} | "
              f"{seconds:.0f} |")
        apnjax.save(result, f"train_grf_{name}.apnjax")


if __name__ == "__main__":
    main()
