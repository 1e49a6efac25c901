"""How many RK4 substeps a gridded field needs: flight error against cost, per preset.

For each preset, random action sequences of max_steps steps are flown with a range of
substeps and with a reference 2048 substeps per step (``apnjax.env.integration_error``); the
table gives the largest end-point distance, whether every flight ended the same way (arrived,
left the domain or ran out of steps at the same step), the largest move of one substep in
node spacings at the field's top speed, and the cost of one environment step. The default
(``substeps=None``) is marked: ``apnjax.dynamics.resolving_substeps``.

    python benchmarks/integration_accuracy.py [--presets grf4-I grf2-I] [--sequences 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
import warnings

import jax

import apnjax
from apnjax import dynamics, env

SUBSTEPS = (1, 2, 4, 6, 8, 12, 16, 24, 32)
REFERENCE_SUBSTEPS = 2048


def _step_cost(params, agents: int = 1000) -> float:
    """Microseconds of one vmapped env.step per agent (compile excluded)."""
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(jax.random.key(0), agents), params)
    actions = jax.random.randint(jax.random.key(1), (agents,), 0, params.n_headings)
    step = jax.jit(jax.vmap(env.step, in_axes=(None, 0, 0, None)))
    jax.block_until_ready(step(None, state, actions, params))
    start = time.perf_counter()
    for _ in range(5):
        jax.block_until_ready(step(None, state, actions, params))
    return (time.perf_counter() - start) / 5 / agents * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["grf4-I", "grf4-II", "grf2-I",
                                                         "grf2-II"])
    parser.add_argument("--sequences", type=int, default=8)
    args = parser.parse_args()
    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs")
    print(f"{args.sequences} random sequences per row; reference {REFERENCE_SUBSTEPS} substeps")
    print(f"{'preset':<8} {'substeps':>8} {'nodes/substep':>13} {'max end error':>13} "
          f"{'same ends':>9} {'us/step':>8}")
    warnings.simplefilter("ignore", env.UnresolvedFieldWarning)
    for name in args.presets:
        base = apnjax.preset(name).env
        for substeps in sorted({*SUBSTEPS, base.substeps}):
            params = dataclasses.replace(base, substeps=substeps)
            error = env.integration_error(params, sequences=args.sequences,
                                          refinement=REFERENCE_SUBSTEPS // substeps)
            moved = dynamics.substep_move(base.field, float(base.dt) / substeps, base.v0)
            mark = " (default)" if substeps == base.substeps else ""
            print(f"{name:<8} {substeps:>8} {moved:>13.1f} {error.end_distance.max():>13.2e} "
                  f"{str(bool(error.outcome_agrees.all())):>9} {_step_cost(params):>8.2f}{mark}")


if __name__ == "__main__":
    main()
