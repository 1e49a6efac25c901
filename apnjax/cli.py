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


def _train(args: argparse.Namespace) -> int:
    import dataclasses

    from apnjax import config, io, optimal, preset
    from apnjax.evaluate import format_summary, summarize
    from apnjax.train import train

    chosen = preset(args.preset, mode=args.mode)
    env = dataclasses.replace(chosen.env, charge_partial_step=not args.paper_reward)
    changes = {} if args.updates is None else {"n_updates": args.updates}
    try:
        cfg = config.from_preset(dataclasses.replace(chosen, env=env), **changes)
    except ValueError as error:  # e.g. --updates not a multiple of the curve interval
        raise SystemExit(f"apnjax train: {error}") from error
    try:
        reference = optimal.exact(env.field, env.start, env.target, v0=env.v0,
                                  radius=env.target_radius).time
    except TypeError:  # no closed-form optimum for this field
        reference = None
    reward = "paper reward (whole steps)" if args.paper_reward else "reward per time used"
    print(f"preset {chosen.name}, {cfg.mode} mode, {args.seeds} seeds, {cfg.n_updates} "
          f"updates, {reward}")
    result = train(cfg, seeds=args.seeds, key=args.key, progress=not args.quiet)
    print(format_summary(summarize(result, reference)))
    if reference is not None:
        floor = math.ceil(reference / env.dt) * env.dt
        print(f"(a whole-step reward cannot tell arrivals within a step apart: its best is "
              f"{math.ceil(reference / env.dt)} steps, arrival in ({reference:.4f}, {floor:.4f}])")
    if args.save:
        io.save(result, args.save)
        print(f"saved to {args.save}")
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
    learn = commands.add_parser(
        "train", help="train a few seeds and print the headline figures (the default)"
    )
    learn.add_argument("--preset", default="linear-I", choices=PRESETS)
    learn.add_argument("--mode", default="fast", choices=("fast", "paper"))
    learn.add_argument("--seeds", type=int, default=4)
    learn.add_argument("--updates", type=int, default=None,
                       help="number of updates (default: the mode's)")
    learn.add_argument("--key", type=int, default=0, help="random seed")
    learn.add_argument("--paper-reward", action="store_true",
                       help="charge every step in full (the paper) instead of the time used")
    learn.add_argument("--save", default=None, help="write the result to this file")
    learn.add_argument("--quiet", action="store_true", help="no progress bar")
    learn.set_defaults(run=_train)
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["train", *(argv or [])])
    if args.command == "demo" and not math.isfinite(args.heading):
        parser.error("--heading must be finite")
    if args.command == "train" and args.seeds < 1:
        parser.error("--seeds must be >= 1")
    return args.run(args)
