"""PPO (the fast recipe) next to synchronous A2C on linear-I, 20 seeds (issue 11, section 3).

A2C gets the fast recipe's batches (256 auto-resetting envs x 16 steps), learning rates and
their decay, gradient clip, entropy bonus and networks; it takes one gradient step per
batch where PPO takes two epochs of clipped steps. Two A2C runs: as many updates as PPO
(the same environment samples) and twice as many (the same gradient steps). Prints, per
run: seeds whose greedy path reaches the target, the median greedy arrival time and its gap
to the ball optimum (apnjax.optimal.exact), the updates and seconds until 90% of the seeds
arrive within 2% of it, and the run's wall-clock (compilation timed apart).

    python benchmarks/algorithms.py            # about 10 minutes on 2 CPU cores
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from apnjax import agents, config, optimal, preset
from apnjax.evaluation import format_summary, summarize
from apnjax.training import train


def a2c_like(cfg: config.TrainConfig) -> agents.A2C:
    """An ``A2C`` with every setting it shares with ``cfg.algorithm``."""
    return agents.A2C(**{f.name: getattr(cfg.algorithm, f.name)
                         for f in dataclasses.fields(agents.A2C)})


def run(name: str, cfg: config.TrainConfig, seeds: int, reference: float) -> dict:
    print(f"\n== {name}: {cfg.algorithm.name}, {cfg.n_updates} updates", flush=True)
    started = time.perf_counter()
    train(cfg, seeds=seeds, progress=False, stop_after=cfg.curve_every)  # compiles
    compile_seconds = time.perf_counter() - started
    result = train(cfg, seeds=seeds, progress=False)
    summary = summarize(result, reference)
    print(format_summary(summary))
    print(f"compilation and one chunk: {compile_seconds:.0f} s")
    return dict(name=name, algorithm=cfg.algorithm.name, summary=summary)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=800, help="PPO's updates")
    args = parser.parse_args()

    env = preset("linear-I").env
    reference = optimal.exact(env.field, env.start, env.target, v0=env.v0,
                              radius=env.target_radius).time
    print(f"linear-I, {args.seeds} seeds, paper reward; ball optimum T* = {reference:.4f}")
    ppo = config.fast(env, n_updates=args.updates)
    a2c = config.replace(ppo, algorithm=a2c_like(ppo))
    runs = [
        run("the fast recipe", ppo, args.seeds, reference),
        run("A2C, the same samples", a2c, args.seeds, reference),
        run("A2C, the same gradient steps", config.replace(a2c, n_updates=2 * args.updates),
            args.seeds, reference),
    ]
    print("\n| run | algorithm | updates | seeds reaching | median T | gap | 90% within 2% at "
          "| seconds |")
    print("|---|---|---|---|---|---|---|---|")
    for r in runs:
        s = r["summary"]
        goal = (f"update {s.goal_update}, {s.goal_seconds:.0f} s" if s.goal_update is not None
                else "not reached")
        print(f"| {r['name']} | {r['algorithm']} | {s.updates} | {s.reached}/{s.seeds} | "
              f"{s.median_time:.4f} | {100 * s.median_gap:+.2f}% | {goal} | {s.seconds:.0f} |")

if __name__ == "__main__":
    main()
