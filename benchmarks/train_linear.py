"""Trains A2C on linear-I (k = 0.6, 53 x 53 cells, dt = 0.1), 20 seeds, in fast and paper mode.

Prints, per run: the seeds whose greedy path reaches the target, the median greedy arrival
time against the ball optimum (apnjax.optimal.exact), the episodes and wall-clock it took
until at least 90% of the seeds arrive with a median within 2% (and 1%) of the optimum, and
the live agent-steps/s. Paper mode needs the paper's 260k episodes per seed, far beyond a
benchmark's budget: it runs for a bounded time and the full length is projected from the
measured speed.

    python benchmarks/train_linear.py                 # everything, about 15 minutes
    python benchmarks/train_linear.py --skip-paper    # fast mode only

Wall-clock depends on the machine and on what else runs on it; compilation is timed apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

from apnjax import config, optimal, preset
from apnjax.evaluation import format_summary, summarize
from apnjax.training import train


def _run(name: str, cfg: config.TrainConfig, seeds: int, reference: float,
         time_limit: float | None = None) -> dict:
    print(f"\n== {name}")
    started = time.perf_counter()
    train(cfg, seeds=seeds, progress=False, stop_after=cfg.curve_every)  # compiles
    warmup_seconds = time.perf_counter() - started
    result = train(cfg, seeds=seeds, progress=True, time_limit=time_limit)
    summary = summarize(result, reference)
    within_1 = summarize(result, reference, tolerance=0.01)
    print(format_summary(summary))
    if within_1.goal_update is not None:
        print(f"within 1%: update {within_1.goal_update}, {within_1.goal_episodes:.0f} "
              f"episodes per seed, {within_1.goal_seconds:.0f} s")
    else:
        print("within 1%: not reached")
    print(f"warm-up (compilation and one chunk): {warmup_seconds:.0f} s")
    return dict(name=name, summary=summary, within_1=within_1, result=result)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--paper-seconds", type=float, default=300.0,
                        help="wall-clock budget of the paper-mode run")
    parser.add_argument("--dense-seconds", type=float, default=60.0,
                        help="wall-clock budget of the dense-Adam paper-mode speed run")
    parser.add_argument("--skip-paper", action="store_true")
    args = parser.parse_args()

    linear = preset("linear-I")
    env = linear.env
    reference = optimal.exact(env.field, env.start, env.target, v0=env.v0,
                              radius=env.target_radius).time
    floor_steps = math.ceil(reference / env.dt)
    print(f"linear-I, {args.seeds} seeds: ball optimum T* = {reference:.4f}; a whole-step "
          f"reward's best is {floor_steps} steps, arrival in ({reference:.4f}, "
          f"{floor_steps * env.dt:.4f}] (+{100 * (floor_steps * env.dt / reference - 1):.1f}%)")

    partial = dataclasses.replace(env, charge_partial_step=True)
    runs = [
        _run("fast mode, paper reward (every step charged in full)", config.fast(env),
             args.seeds, reference),
        _run("fast mode, reward per time used (charge_partial_step=True)",
             config.fast(partial), args.seeds, reference),
    ]
    if not args.skip_paper:
        paper = config.paper(linear, row_updates="lazy", curve_every=100)
        runs.append(_run("paper mode (A2C, Algorithm 1), lazy row Adam, bounded time", paper,
                         args.seeds, reference, time_limit=args.paper_seconds))
        dense = config.paper(linear, curve_every=10)
        runs.append(_run("paper mode, dense Adam (as PyTorch), speed only", dense, args.seeds,
                         reference, time_limit=args.dense_seconds))
        print()
        for run in runs[2:]:
            summary = run["summary"]
            per_episode = summary.seconds / summary.episodes
            print(f"{run['name']}: {summary.episodes:.0f} of {linear.training_episodes} "
                  f"episodes per seed in {summary.seconds:.0f} s; at this speed the paper's "
                  f"length takes {per_episode * linear.training_episodes / 3600:.1f} h")

    print("\n| run | reached | median T | gap | 2%: episodes, s | 1%: episodes, s | "
          "live steps/s | live fraction |")
    print("|---|---|---|---|---|---|---|---|")
    for run in runs:
        s, one = run["summary"], run["within_1"]

        def goal(x):
            return "-" if x.goal_update is None else f"{x.goal_episodes:.0f}, {x.goal_seconds:.0f}"

        print(f"| {run['name']} | {s.reached}/{s.seeds} | {s.median_time:.4f} | "
              f"{100 * s.median_gap:+.2f}% | {goal(s)} | {goal(one)} | "
              f"{s.steps_per_second:,.0f} | {s.live_fraction:.2f} |")


if __name__ == "__main__":
    main()
