"""SI Fig. D.1: classical planners on linear flows and tabular Q-learning on the shear flow.

(a, b) Dijkstra and A* with the SI's temporal cost on the linear flow (k x, 0), k = 0.35 and
0.5, from (0, 0) to (5, 5) on cells of 0.1, with the 8-point stencil of the SI and a 16-point
one: the planner's own time, the time of its path flown in the true field, and the gap to T*.
(c) Tabular Q-learning with the SI's hyperparameters on the shear flow k = -0.8 over 20
seeds: success count and the spread of the greedy paths and their travel times.

Usage:
    python benchmarks/baselines.py [--q-steps 4000000] [--seeds 20] [--figure d1.png]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from apnjax import fields, optimal
from apnjax.baselines import planners, qlearning

LINEAR_BOX = (-0.15, 5.15, -0.15, 5.15)  # the linear presets' domain
START, TARGET, SPACING = (0.0, 0.0), (5.0, 5.0), 0.1


def run_planners():
    """Prints panel (a, b) and returns the 8-neighbour Dijkstra results by k."""
    print("(a, b) linear flow (k x, 0), (0, 0) -> (5, 5), cells of 0.1, point target")
    print(f"{'k':>5} {'stencil':>7} {'method':>8} {'planned':>8} {'flown':>8} {'T*':>7} "
          f"{'gap planned':>11} {'gap flown':>9} {'nodes':>5} {'s':>5}")
    shown = {}
    for k in (0.35, 0.5):
        optimum = optimal.exact(fields.linear(k), START, TARGET).time
        for neighbours in planners.STENCILS:
            for method in planners.METHODS:
                began = time.perf_counter()
                result = planners.plan(
                    fields.linear(k), LINEAR_BOX, START, TARGET, SPACING,
                    method=method, neighbours=neighbours,
                )
                seconds = time.perf_counter() - began
                print(f"{k:5.2f} {neighbours:7d} {method:>8} {result.planned_time:8.4f} "
                      f"{result.followed_time:8.4f} {optimum:7.4f} "
                      f"{result.planned_time / optimum - 1:+11.2%} "
                      f"{result.followed_time / optimum - 1:+9.2%} {len(result.path):5d} "
                      f"{seconds:5.2f}")
                if neighbours == 8 and method == "dijkstra":
                    shown[k] = result
    return shown


def run_qlearning(n_steps: int, seeds: int):
    """Prints panel (c) and returns the training result."""
    params = qlearning.si_shear_env()
    print(f"\n(c) tabular Q-learning, shear flow k = -0.8, {params.resolution[0]} x "
          f"{params.resolution[1]} cells, dt {params.dt:g}, target radius "
          f"{params.target_radius:g}, lr 0.1, epsilon 0.25, discount 0.9, "
          f"{n_steps:,} steps x {seeds} seeds")
    keys = jax.random.split(jax.random.key(0), seeds)
    began = time.perf_counter()
    result = jax.block_until_ready(qlearning.train(params, keys, n_steps))
    seconds = time.perf_counter() - began
    print(f"training: {seconds:.1f} s (with compilation), "
          f"{seeds * n_steps / seconds:,.0f} agent-steps/s")
    greedy = result.greedy
    arrived = np.asarray(greedy.arrived)
    times = np.asarray(greedy.time)[arrived]
    print(f"greedy paths reaching the target: {arrived.sum()} / {seeds}; training episodes "
          f"per seed {np.median(result.episodes):,.0f} (median), of which arrived "
          f"{np.median(result.arrivals):.0f} (median)")
    if arrived.any():
        optimum = optimal.exact(params.field, params.start, params.target,
                                radius=params.target_radius).time
        gaps = times / optimum - 1
        print(f"travel time of reaching paths: median {np.median(times):.3f}, min "
              f"{times.min():.3f}, max {times.max():.3f}; gap to the ball optimum T* = "
              f"{optimum:.4f}: median "
              f"{np.median(gaps):+.1%}, min {gaps.min():+.1%}, max {gaps.max():+.1%}")
    print("seed  end        time    closest to target  x-range (optimum: +-0.160)")
    target = np.asarray(params.target)
    for seed in range(seeds):
        path = np.asarray(greedy.positions[seed])[: int(greedy.length[seed]) + 1]
        end = ("arrived" if arrived[seed] else
               "left" if bool(greedy.left_domain[seed]) else "time limit")
        closest = np.linalg.norm(path - target, axis=-1).min()
        print(f"{seed:4d}  {end:10} {float(greedy.time[seed]):6.3f}  {closest:17.3f}  "
              f"[{path[:, 0].min():+.3f}, {path[:, 0].max():+.3f}]")
    return params, result


def draw(path, lattice_results, params, q_result):
    """Saves the three panels of Fig. D.1 (without the exact paths) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 3, figsize=(13, 4.5))
    for axis, (k, result) in zip(axes[:2], lattice_results.items(), strict=False):
        axis.plot(*result.path.T, color="purple", label="Dijkstra / A* lattice path")
        axis.plot(*result.followed_path.T, "k:", label="flown in the true field")
        axis.set(title=f"linear flow k = {k}", xlabel="x", ylabel="y", aspect="equal")
        axis.legend(loc="upper left", fontsize=8)
    greedy = q_result.greedy
    for seed in range(len(greedy.arrived)):
        positions = np.asarray(greedy.positions[seed])[: int(greedy.length[seed]) + 1]
        axes[2].plot(*positions.T, alpha=0.8 if bool(greedy.arrived[seed]) else 0.25)
    axes[2].plot(*np.array([params.start, params.target]).T, "ko")
    x_min, x_max, y_min, y_max = params.domain
    axes[2].set(title="Q-learning greedy paths, shear k = -0.8", xlim=(x_min, x_max),
                ylim=(y_min, y_max), aspect="equal", xlabel="x", ylabel="y")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    print(f"figure saved to {path}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--q-steps", type=int, default=4_000_000,
                        help="Q-learning environment steps per seed (SI: 4e6 generations)")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--figure", help="save Fig. D.1 to this image file")
    arguments = parser.parse_args()
    lattice_results = run_planners()
    params, q_result = run_qlearning(arguments.q_steps, arguments.seeds)
    if arguments.figure:
        draw(arguments.figure, lattice_results, params, q_result)


if __name__ == "__main__":
    main()
