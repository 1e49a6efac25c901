"""How far the noisy arrival time depends on the substeps: the bias of detecting arrival only
on each substep's chord.

A swimmer in still fluid aims at the target after every step (action = the heading nearest
the direction to the target), with translational and rotational diffusion. For each number of
substeps per step, ``--episodes`` Monte-Carlo episodes give the mean arrival time and its
standard error; the finest is the reference. A Brownian path can enter and leave the ball
between two substep ends, which the chord test misses, so coarse substeps arrive late.

    python benchmarks/noise_arrival.py [--episodes 4000] [--dt 0.1]
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import env, fields
from apnjax.env import EnvParams


def arrival_times(params: EnvParams, episodes: int, seed: int = 0) -> np.ndarray:
    """Arrival times (inf where the episode did not arrive) of the aim-at-target policy."""
    target = jnp.asarray(params.target, dtype=jnp.float32)
    centres = env.cell_centers(params)

    def policy(key, obs):
        del key
        # The centre of the observed cell: the policy sees what the agents see.
        offset = target - centres[obs]
        angle = jnp.arctan2(offset[1], offset[0])
        return jnp.round(angle / (2 * jnp.pi) * params.n_headings).astype(jnp.int32) % \
            params.n_headings

    def one(key):
        trajectory = env.rollout(key, params, policy)
        return jnp.where(trajectory.arrived, trajectory.time, jnp.inf)

    keys = jax.random.split(jax.random.key(seed), episodes)
    return np.asarray(jax.jit(jax.vmap(one))(keys))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4000)
    parser.add_argument("--dt", type=float, default=0.1)
    parser.add_argument("--translational", type=float, default=0.01, help="D_t")
    parser.add_argument("--rotational", type=float, default=0.1, help="D_r")
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 2, 4, 8, 16, 64])
    args = parser.parse_args()
    base = EnvParams(field=fields.linear(0.0), domain=(-1.0, 6.0, -1.0, 6.0), start=(0.0, 0.0),
                     target=(5.0, 5.0), target_radius=args.dt, dt=args.dt, resolution=(70, 70),
                     max_steps=round(20 / args.dt), translational_diffusion=args.translational,
                     rotational_diffusion=args.rotational)
    print(f"still fluid, aim at the target every dt = {args.dt}, D_t = {args.translational}, "
          f"D_r = {args.rotational}, radius {args.dt}, {args.episodes} episodes")
    rows = []
    for substeps in args.substeps:
        times = arrival_times(dataclasses.replace(base, substeps=substeps), args.episodes)
        arrived = np.isfinite(times)
        rows.append((substeps, arrived.mean(), times[arrived].mean(),
                     times[arrived].std() / np.sqrt(arrived.sum())))
    reference = rows[-1][2]
    print("| substeps | arrived | mean arrival time | standard error | bias vs finest |")
    print("|---|---|---|---|---|")
    for substeps, fraction, mean, error in rows:
        print(f"| {substeps} | {fraction:.3f} | {mean:.4f} | {error:.4f} | "
              f"{mean - reference:+.4f} |")


if __name__ == "__main__":
    main()
