"""Learning under noise on linear-I (issue 14, section 3): the learned policy's expected cost
next to the optimum under noise and the deterministic optimum's policy flown with noise.

For each rotational diffusion D_r (translational D_t fixed), ``apnjax.noise_comparison``
trains the fast recipe (PPO) on the noisy environment, flies every seed's greedy policy, the
optimum under noise (``optimal.stochastic``) and the deterministic plan in that environment,
all judged by the same flights and count: arrival time, or the time until leaving the domain
plus the exit cost (20, the preset's boundary penalty in time).

    python benchmarks/noise_learning.py --d-r 0.3            # one noise level, ~1 h on 2 cores
    python benchmarks/noise_learning.py --d-r 0.03 0.3 1 --figure docs/noise
"""

from __future__ import annotations

import argparse

import apnjax
from apnjax import config, noise_comparison
from apnjax.figures import write_figure
from apnjax.optimal import markov_chain


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--d-t", type=float, default=0.01)
    parser.add_argument("--d-r", type=float, nargs="+", default=[0.3])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=config.NOISY_UPDATES,
                        help="updates of training (default: the fast recipe's under noise)")
    parser.add_argument("--grid", type=int, default=241)
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--figure", default=None, help="write the figure to this stem")
    args = parser.parse_args()

    env = apnjax.preset("linear-I").env
    exit_time = noise_comparison.exit_cost(env)
    plan = markov_chain.stochastic(env.field, env.domain, env.start, env.target,
                                   radius=env.target_radius, grid=args.grid,
                                   exit_time=exit_time, decision_interval=env.dt,
                                   n_headings=env.n_headings, v0=env.v0)
    print(f"linear-I, D_t = {args.d_t:g}, {args.seeds} seeds x {args.updates} updates (fast "
          f"recipe), flights of {args.episodes} episodes, exit cost {exit_time:g}; "
          f"deterministic optimum on the grid {plan.time:.4f}", flush=True)
    rows = []
    for d_r in args.d_r:
        rows.append(noise_comparison.compare_under_noise(
            env, args.d_t, d_r, seeds=args.seeds, n_updates=args.updates, grid=args.grid,
            episodes=args.episodes, plan=plan))
        print(noise_comparison.table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(noise_comparison.table(rows))
    if args.figure:
        for path in write_figure(noise_comparison.figure(rows), args.figure):
            print("wrote", path)


if __name__ == "__main__":
    main()
