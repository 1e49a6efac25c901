"""Learning under noise on linear-I (issue 14, section 3): the learned policy's expected cost
next to the optimum under noise and the deterministic optimum's policy flown with noise.

For each rotational diffusion D_r (translational D_t fixed): train the fast recipe (PPO) on
the noisy environment; fly every seed's greedy policy (the argmax action of its cell) in the
noisy environment (``evaluation.noisy_greedy_flights``, all seeds in one program); solve
``optimal.stochastic`` for the same noise and fly its policy; fly the deterministic optimum's
policy (D = 0 on the same grid). All three are judged by the same flights and the same
count: arrival time, or the time until leaving the domain plus the exit cost (20, the
preset's boundary penalty in time).

    python benchmarks/noise_learning.py --d-r 0.3            # one noise level, ~20 minutes
    python benchmarks/noise_learning.py --d-r 0.03 0.3 1     # the figure's three points
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import apnjax
from apnjax import config
from apnjax.evaluation import noisy_greedy_flights
from apnjax.optimal import markov_chain


def _summary(costs: np.ndarray) -> str:
    return f"{costs.mean():.4f} +- {costs.std() / np.sqrt(costs.size):.4f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--d-t", type=float, default=0.01)
    parser.add_argument("--d-r", type=float, nargs="+", default=[0.3])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=800)
    parser.add_argument("--grid", type=int, default=241)
    parser.add_argument("--episodes", type=int, default=2000)
    args = parser.parse_args()

    base = apnjax.preset("linear-I").env
    exit_time = float(base.boundary_penalty_multiplier * base.max_steps * base.dt)
    solve = dict(radius=base.target_radius, grid=args.grid, exit_time=exit_time,
                 decision_interval=base.dt, n_headings=base.n_headings)
    plan = markov_chain.stochastic(base.field, base.domain, base.start, base.target, **solve)
    print(f"linear-I, D_t = {args.d_t:g}, {args.seeds} seeds x {args.updates} updates (fast "
          f"recipe), flights of {args.episodes} episodes, exit cost {exit_time:g}; "
          f"deterministic optimum on the grid {plan.time:.4f}")
    rows = []
    for d_r in args.d_r:
        noisy = dataclasses.replace(base, translational_diffusion=args.d_t,
                                    rotational_diffusion=d_r, substeps=None)
        started = time.perf_counter()
        result = apnjax.train(config.fast(noisy, n_updates=args.updates), seeds=args.seeds,
                              progress=False)
        train_seconds = time.perf_counter() - started
        # Every seed's greedy policy flown in one vmapped program: (seeds, episodes).
        flights = markov_chain.Flights.of(noisy_greedy_flights(
            result.params, result.config, batch_ndim=1, episodes=args.episodes))
        learned = flights.cost(exit_time).mean(axis=1)
        best = markov_chain.stochastic(base.field, base.domain, base.start, base.target,
                                       translational_diffusion=args.d_t,
                                       rotational_diffusion=d_r, **solve)
        optimum = markov_chain.fly(best, noisy, args.episodes).cost(exit_time)
        naive = markov_chain.fly(plan, noisy, args.episodes, key=1).cost(exit_time)
        rows.append((d_r, np.median(learned), learned.min(), best.time, optimum, naive,
                     train_seconds))
        print(f"D_r = {d_r:g}: learned median {np.median(learned):.4f} (best seed "
              f"{learned.min():.4f}; {train_seconds:.0f} s training); optimum under noise "
              f"{best.time:.4f}, flown {_summary(optimum)}; deterministic plan flown "
              f"{_summary(naive)}", flush=True)
    print("\n| D_r | learned, median of seeds | best seed | optimum under noise: chain | "
          "flown | deterministic plan flown | training s |")
    print("|---|---|---|---|---|---|---|")
    for d_r, median, low, chain, optimum, naive, seconds in rows:
        print(f"| {d_r:g} | {median:.4f} | {low:.4f} | {chain:.4f} | {_summary(optimum)} | "
              f"{_summary(naive)} | {seconds:.0f} |")


if __name__ == "__main__":
    main()
