"""The optimum under noise (apnjax.optimal.stochastic) on linear-I: grid convergence and a
Monte-Carlo check of its own policy in the noisy environment (issue 14, section 2).

For each grid: the deterministic limit (D = 0) against the exact optimum; with
translational noise (D_t = 0.01) and with rotational noise (D_r = 0.3), the chain's least
expected cost next to the mean cost of its policy flown in the environment (4,000 episodes,
the environment's dt = 0.1, RK4 substeps with Euler-Maruyama kicks), and the deterministic
optimum's policy flown with the same noise ("plan without noise, then suffer it"). Leaving
the domain costs 20 time units (the preset's boundary penalty of 200 steps of 0.1).

    python benchmarks/stochastic_optimum.py                 # grids 161 241 321, ~30 min
    python benchmarks/stochastic_optimum.py --grids 161     # a few minutes
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import apnjax
from apnjax import noise_comparison
from apnjax.optimal import markov_chain as st


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grids", type=int, nargs="+", default=[161, 241, 321])
    parser.add_argument("--episodes", type=int, default=4000)
    args = parser.parse_args()

    env = apnjax.preset("linear-I").env
    exit_time = noise_comparison.exit_cost(env)
    exact = apnjax.optimal.exact(env.field, env.start, env.target, v0=env.v0,
                                 radius=env.target_radius).time
    print(f"linear-I: exact T* = {exact:.4f}; exit cost {exit_time:g}; "
          f"{args.episodes} episodes per flight")
    print("| grid | noise | chain E[T] | iterations | s | its policy flown | arrive | "
          "D = 0 policy flown |")
    print("|---|---|---|---|---|---|---|---|")
    for grid in args.grids:
        solve = dict(radius=env.target_radius, grid=grid, exit_time=exit_time,
                     decision_interval=env.dt, n_headings=env.n_headings)
        started = time.perf_counter()
        plan = st.stochastic(env.field, env.domain, env.start, env.target, **solve)
        seconds = time.perf_counter() - started
        print(f"| {grid} | none | {plan.time:.4f} ({100 * (plan.time / exact - 1):+.2f}% vs "
              f"exact) | {plan.iterations} | {seconds:.0f} | | | |", flush=True)
        for d_t, d_r in ((0.01, 0.0), (0.0, 0.3)):
            started = time.perf_counter()
            best = st.stochastic(env.field, env.domain, env.start, env.target,
                                 translational_diffusion=d_t, rotational_diffusion=d_r, **solve)
            seconds = time.perf_counter() - started
            noisy = dataclasses.replace(env, translational_diffusion=d_t,
                                        rotational_diffusion=d_r, substeps=None)
            flown = st.fly(best, noisy, episodes=args.episodes)
            naive = st.fly(plan, noisy, episodes=args.episodes, key=1)
            cost, naive_cost = flown.cost(exit_time), naive.cost(exit_time)
            error = cost.std() / np.sqrt(cost.size)
            naive_error = naive_cost.std() / np.sqrt(naive_cost.size)
            print(f"| {grid} | D_t {d_t:g}, D_r {d_r:g} | {best.time:.4f} | {best.iterations} | "
                  f"{seconds:.0f} | {cost.mean():.4f} +- {error:.4f} | "
                  f"{np.isfinite(flown.arrival_time).mean():.3f} | "
                  f"{naive_cost.mean():.4f} +- {naive_error:.4f} |", flush=True)


if __name__ == "__main__":
    main()
