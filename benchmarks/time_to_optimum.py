"""Time to the optimum on linear-I (issue 6): wall-clock until the median greedy arrival time
of 20 seeds is within 2%, 1% and 0.5% of the ball optimum, with at least 90% of the seeds
arriving, in fast mode (PPO); for the final policies of each curve point and for the best
policies kept by then (``TrainResult.best_params``).

    python benchmarks/time_to_optimum.py                    # 20 seeds, key 0, ~5 minutes
    python benchmarks/time_to_optimum.py --key 1 --json out.json
    python benchmarks/time_to_optimum.py --greedy mode     # each cell's most probable heading
    python benchmarks/time_to_optimum.py --cold            # from the call, compilation included

The recipe (``RECIPE`` below) is ``config.fast`` with the reward per time used
(``charge_partial_step=True``, so the return is -0.1 T / dt plus the goal reward), Monte-Carlo
advantages (GAE lambda 1.0), twice the default length with the learning rate decaying to
5% of its start, and the greedy policy by each cell's most probable heading. Compilation and
one warm-up chunk are timed apart and the goal times count from the start of the timed run;
with ``--cold`` there is no warm-up, and the goal times count from the one ``train`` call,
compilation included (issue 13's measure). Wall-clock depends on the machine and on what else
runs on it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time

import jax
import numpy as np

from apnjax import config, optimal, preset
from apnjax.evaluation import summarize
from apnjax.training import train

# Each cell's most probable heading: on this reward the kept policies' median came to +0.79%
# by it and +0.91% by the heading nearest the mean (BENCHMARKS.md, "The greedy heading: mode
# or mean").
RECIPE = dict(gae_lambda=1.0, n_updates=1600, final_lr_fraction=0.05, greedy="mode")
TIME_LIMIT = 420.0  # seconds: a bound on the timed run, not part of the recipe
TOLERANCES = (0.02, 0.01, 0.005)
# "final": each curve point's greedy paths; "best": the policies kept by then (each seed's
# soonest greedy arrival so far, ``TrainResult.best_params``).
POLICIES = ("final", "best")


def _goal(result, reference: float, tolerance: float, policy: str) -> dict:
    summary = summarize(result, reference, tolerance=tolerance, policy=policy)
    return dict(tolerance=tolerance, policy=policy, update=summary.goal_update,
                episodes_per_seed=summary.goal_episodes, seconds=summary.goal_seconds)


def _goal_line(goal: dict) -> str:
    label = f"{goal['policy']} policies within {100 * goal['tolerance']:g}%"
    if goal["update"] is None:
        return f"{label}: not reached"
    return (f"{label}: update {goal['update']}, {goal['episodes_per_seed']:,.0f} episodes per "
            f"seed, {goal['seconds']:.0f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--key", type=int, default=0)
    parser.add_argument("--greedy", default=None, choices=config.GREEDY_RULES,
                        help="how the greedy policy reads a cell's heading (TrainConfig.greedy;"
                        " default: RECIPE's)")
    parser.add_argument("--cold", action="store_true",
                        help="no warm-up: time the goals from the train call, compilation "
                        "included")
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args()

    linear = preset("linear-I")
    env = dataclasses.replace(linear.env, charge_partial_step=True)
    reference = optimal.exact(env.field, env.start, env.target, v0=env.v0,
                              radius=env.target_radius).time
    floor_steps = math.ceil(reference / env.dt)
    floor_gap = floor_steps * env.dt / reference - 1.0
    cfg = config.fast(env, **{**RECIPE, **({"greedy": args.greedy} if args.greedy else {})})
    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs")
    print(f"linear-I, {args.seeds} seeds, key {args.key}: ball optimum T* = {reference:.6f}; "
          f"1% goal: median <= {reference * 1.01:.4f}; a whole-step reward's best is "
          f"{floor_steps} steps, T in ({reference:.4f}, {floor_steps * env.dt:.4f}] "
          f"(+{100 * floor_gap:.2f}%)")
    print(f"recipe: config.fast(env with charge_partial_step=True, {RECIPE}), "
          f"greedy={cfg.greedy!r}")

    warmup_seconds = None
    if args.cold:
        print("no warm-up: the goal times count from the train call, compilation included")
    else:
        started = time.perf_counter()
        train(cfg, seeds=args.seeds, key=args.key, progress=False, stop_after=cfg.curve_every)
        warmup_seconds = time.perf_counter() - started
        print(f"warm-up (compilation and one chunk of {cfg.curve_every} updates): "
              f"{warmup_seconds:.0f} s")

    result = train(cfg, seeds=args.seeds, key=args.key, progress=True, time_limit=TIME_LIMIT)
    final = summarize(result, reference)
    best = summarize(result, reference, policy="best")
    goals = [_goal(result, reference, tolerance, policy) for policy in POLICIES
             for tolerance in TOLERANCES]
    times = np.asarray(result.arrival_time, np.float64)
    best_times = np.asarray(result.state.best.time, np.float64)
    print(f"greedy paths reaching the target: {final.reached}/{final.seeds}")
    print(f"median greedy arrival time: {final.median_time:.4f} (gap "
          f"{100 * final.median_gap:+.2f}%; step-count floor of the paper reward "
          f"+{100 * floor_gap:.2f}%)")
    print("per seed: " + ", ".join(f"{t:.4f}" for t in np.sort(times)))
    print(f"best policies kept: {best.reached}/{best.seeds} arrive, median "
          f"{best.median_time:.4f} (gap {100 * best.median_gap:+.2f}%)")
    print("per seed: " + ", ".join(f"{t:.4f}" for t in np.sort(best_times)))
    if args.cold:
        print(f"first curve point (update {cfg.curve_every}, compilation included): "
              f"{result.wall_seconds[0]:.0f} s")
    for goal in goals:
        print(_goal_line(goal))
    print(f"{final.updates} updates, {final.episodes:,.0f} episodes per seed, "
          f"{final.seconds:.0f} s; {final.steps_per_second:,.0f} live agent-steps/s")

    if args.json:
        figures = dict(
            jax=jax.__version__, devices=[str(d) for d in jax.devices()],
            cpu_count=os.cpu_count(), seeds=args.seeds, key=args.key, recipe=RECIPE,
            greedy=cfg.greedy, cold=args.cold,
            charge_partial_step=True, reference_time=float(reference),
            floor_steps=floor_steps, floor_gap=floor_gap, warmup_seconds=warmup_seconds,
            reached=final.reached, median_time=final.median_time, median_gap=final.median_gap,
            arrival_times=[float(t) for t in times], best_reached=best.reached,
            best_median_time=best.median_time, best_median_gap=best.median_gap,
            best_arrival_times=[float(t) for t in best_times], goals=goals,
            updates=final.updates,
            episodes_per_seed=final.episodes, seconds=final.seconds,
            steps_per_second=final.steps_per_second,
        )
        with open(args.json, "w") as handle:
            json.dump(figures, handle, indent=2)


if __name__ == "__main__":
    main()
