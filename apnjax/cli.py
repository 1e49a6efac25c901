"""The ``apnjax`` command line."""

from __future__ import annotations

import argparse
import math


def _demo(args: argparse.Namespace) -> int:
    import jax
    import jax.numpy as jnp

    from apnjax import env, preset

    config = preset(args.preset)
    params = config.env
    action = round(args.heading / 360.0 * params.n_headings) % params.n_headings
    trajectory = jax.jit(env.rollout, static_argnums=2)(
        jax.random.key(0), params, lambda key, obs: jnp.int32(action)
    )
    end = trajectory.positions[int(trajectory.length)]
    outcome = (
        "reached the target"
        if trajectory.arrived
        else "left the domain" if trajectory.left_domain else "ran out of steps"
    )
    print(f"preset {config.name}: constant heading {360.0 * action / params.n_headings:.1f} deg")
    print(
        f"{outcome} after {int(trajectory.length)} steps, t = {float(trajectory.time):.4f}, "
        f"at (x, y) = ({float(end[0]):.4f}, {float(end[1]):.4f}); "
        f"return {float(trajectory.total_reward):.2f}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``apnjax`` command."""
    from apnjax import PRESETS

    parser = argparse.ArgumentParser(prog="apnjax", description=__doc__)
    commands = parser.add_subparsers(dest="command")
    demo = commands.add_parser("demo", help="roll out a constant heading in a preset")
    demo.add_argument("--preset", default="linear-I", choices=PRESETS)
    demo.add_argument("--heading", type=float, default=72.0, help="heading in degrees")
    demo.set_defaults(run=_demo)
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["demo", *(argv or [])])
    if not math.isfinite(args.heading):
        parser.error("--heading must be finite")
    return args.run(args)
