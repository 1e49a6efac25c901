"""The fast recipe's final policies against the best ones it kept, on the analytic presets.

Every run keeps, seed by seed, the policy of the curve point whose greedy path arrived soonest
(``TrainResult.best_params``). This trains ``config.fast`` on each preset (20 seeds, key 0)
and judges both the final and the kept policies alike: greedy paths re-flown at 16x the
substeps against the ball optimum (``optimal.exact``). Also printed, from the curves (the
training environment's flights) with compilation included in the seconds: when the kept
policies of >= 90% of the seeds first lie within 2% (issue 13's goal), and when >= 90% of them
arrive with their median within 2% (``summarize(..., policy="best")``).

    python benchmarks/best_policy.py                          # the four presets, ~12 minutes
    python benchmarks/best_policy.py --presets shear-II --json out.json
    python benchmarks/best_policy.py --greedy mode   # each cell's most probable heading

Wall-clock depends on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import apnjax
from apnjax import config
from apnjax.evaluation import summarize
from apnjax.optimal.reference import optimal_reference

PRESETS = ("linear-I", "linear-II", "shear-I", "shear-II")
POLICIES = ("final", "best")


def judge(result, reference) -> dict:
    """Re-flown arrivals and gaps of the final and of the kept policies of ``result``."""
    figures = {}
    for policy in POLICIES:
        judged = apnjax.evaluate(result, reference=reference, policy=policy)
        gaps = np.asarray(judged.relative_time_gap, np.float64)
        arrived = np.asarray(judged.reflown_reached)
        figures[policy] = dict(
            arrive=int(arrived.sum()), median_gap=float(np.median(gaps)),
            best_gap=float(np.min(gaps)), within_2=int(np.sum(gaps <= 0.02)),
            gaps=[float(g) for g in gaps])
    return figures


def _greedy(args) -> dict:
    """The ``greedy`` change asked for on the command line (none: the recipe's own)."""
    return {"greedy": args.greedy} if args.greedy else {}


def _goal(summary) -> dict | None:
    if summary.goal_update is None:
        return None
    return dict(update=summary.goal_update, seconds=summary.goal_seconds)


def _all_within(result, reference: float, fraction: float = 0.9,
                tolerance: float = 0.02) -> dict | None:
    """The first curve point at which the kept policies of ``fraction`` of the seeds are
    within ``tolerance`` (a seed counts from its first point within it on)."""
    within = np.asarray(result.curves.greedy_time) <= reference * (1 + tolerance)
    hit = np.flatnonzero(np.logical_or.accumulate(within, axis=1).mean(axis=0) >= fraction)
    if not hit.size:
        return None
    return dict(update=int(result.curves.update[0, hit[0]]),
                seconds=float(result.wall_seconds[hit[0]]))


def _at(goal: dict | None) -> str:
    return "never" if goal is None else f"update {goal['update']}, {goal['seconds']:.0f} s"


def _percent(x: float) -> str:
    return f"{100 * x:+.2f}%" if np.isfinite(x) else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=list(PRESETS))
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--key", type=int, default=0)
    parser.add_argument("--greedy", default=None, choices=config.GREEDY_RULES,
                        help="how the greedy policy reads a cell's heading (TrainConfig.greedy;"
                        " default: the recipe's)")
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args()

    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs; "
          f"config.fast (greedy: {args.greedy or 'as the recipe'}), {args.seeds} seeds, "
          f"key {args.key}, re-flown at 16x")
    print("| preset | final: arrive | final: median | kept: arrive | kept: median | kept: best "
          "| kept within 2% | 90% of the kept within 2% | kept median within 2% | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for name in args.presets:
        cfg = config.fast(apnjax.preset(name), **_greedy(args))
        reference = optimal_reference(cfg.env)
        started = time.perf_counter()
        result = apnjax.train(cfg, seeds=args.seeds, key=args.key, progress=False)
        seconds = time.perf_counter() - started
        figures = judge(result, reference)
        goals = dict(all_within=_all_within(result, reference.time),
                     median_within=_goal(summarize(result, reference.time, policy="best")))
        final, kept = figures["final"], figures["best"]
        print(f"| {name} | {final['arrive']}/{args.seeds} | {_percent(final['median_gap'])} "
              f"| {kept['arrive']}/{args.seeds} | {_percent(kept['median_gap'])} "
              f"| {_percent(kept['best_gap'])} | {kept['within_2']}/{args.seeds} "
              f"| {_at(goals['all_within'])} | {_at(goals['median_within'])} "
              f"| {seconds:.0f} |", flush=True)
        rows.append(dict(preset=name, reference_time=float(reference.time), seconds=seconds,
                         goals=goals, **figures))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(dict(jax=jax.__version__, cpu_count=os.cpu_count(), seeds=args.seeds,
                           key=args.key, greedy=cfg.greedy, rows=rows), handle, indent=2)


if __name__ == "__main__":
    main()
