"""Environment throughput: agent-steps/s of the vmapped, jitted env.step on this machine.

Runs a fixed number of steps of many agents under random headings for four presets (an
analytic flow, the shear flow and a gridded GRF force interpolated with map_coordinates),
excluding compile time, and prints a table. A preset with obstacles (``cylinder-detour``) is
timed also without them (the row marked "-"), which is what the collision test costs.

    python benchmarks/env_throughput.py [--agents 1000] [--steps 200] [--json out.json]
    python benchmarks/env_throughput.py --presets cylinder-detour
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp

import apnjax
from apnjax import env


def make_run(params, agents: int, steps: int):
    def run(key):
        keys = jax.random.split(key, agents)
        _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def one(states, key):
            action_key, step_key = jax.random.split(key)
            actions = jax.random.randint(action_key, (agents,), 0, params.n_headings)
            step_keys = jax.random.split(step_key, agents)
            _, next_states, reward, terminated, truncated, _ = jax.vmap(
                env.step, in_axes=(0, 0, 0, None)
            )(step_keys, states, actions, params)
            # Restart finished agents so that every simulated step is a live one.
            done = terminated | truncated
            states = jax.tree.map(
                lambda fresh, moved: jnp.where(
                    done.reshape(-1, *([1] * (moved.ndim - 1))), fresh, moved
                ),
                jax.vmap(env.reset, in_axes=(0, None))(step_keys, params)[1],
                next_states,
            )
            return states, reward.sum()

        _, rewards = jax.lax.scan(one, states, jax.random.split(key, steps))
        return rewards.sum()

    return jax.jit(run)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--presets", nargs="+", default=["linear-I", "shear-II", "grf4-I",
                                                             "grf2-I"])
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args()
    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs")
    print(f"{args.agents} agents x {args.steps} steps, best of {args.repeats}")
    print(f"{'preset':<16} {'field':<12} {'obstacles':>9} {'substeps':>8} {'compile s':>10} "
          f"{'agent-steps/s':>15} {'substeps/s':>14}")
    rows = []
    cases = []
    for name in args.presets:
        params = apnjax.preset(name).env
        cases.append((name, params))
        if params.obstacles:
            cases.append((name + " -", dataclasses.replace(params, obstacles=())))
    for name, params in cases:
        run = make_run(params, args.agents, args.steps)
        start = time.perf_counter()
        run(jax.random.key(0)).block_until_ready()
        compile_s = time.perf_counter() - start
        best = float("inf")
        for repeat in range(args.repeats):
            start = time.perf_counter()
            run(jax.random.key(repeat + 1)).block_until_ready()
            best = min(best, time.perf_counter() - start)
        rate = args.agents * args.steps / best
        field = type(params.field).__name__
        substeps = getattr(params, "substeps", 1)
        count = len(params.obstacles)
        rows.append(dict(preset=name, field=field, obstacles=count, substeps=substeps,
                         compile_s=compile_s, steps_per_s=rate, substeps_per_s=rate * substeps))
        print(f"{name:<16} {field:<12} {count:>9} {substeps:>8} {compile_s:>10.2f} {rate:>15,.0f}"
              f" {rate * substeps:>14,.0f}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(dict(jax=jax.__version__, cpus=os.cpu_count(), rows=rows), handle, indent=1)


if __name__ == "__main__":
    main()
