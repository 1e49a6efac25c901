"""The ``apnjax`` command line: demo, train, optimal, figure, reproduce.

``apnjax`` alone runs ``apnjax train``: a short fast-recipe training of a few seeds on the
linear-flow preset that prints the learned travel times against the optimum.
"""

from __future__ import annotations

import argparse
import math
import sys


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


_RUN_FILE = "run.json"  # in a checkpoint folder: how `apnjax train` was called


def _resumed_run(args: argparse.Namespace) -> dict:
    """The options of the run checkpointed in ``args.resume``; refuses contradicting ones."""
    import json
    from pathlib import Path

    run_file = Path(args.resume) / _RUN_FILE
    try:
        run = json.loads(run_file.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{args.resume} is not a checkpoint folder of `apnjax train "
                         f"--checkpoint` (no readable {_RUN_FILE}: {error})") from error
    given = {"preset": args.preset, "recipe": args.recipe, "updates": args.updates,
             "seeds": args.seeds, "key": args.key,
             "paper_reward": args.paper_reward or None, "polish": args.polish or None}
    for name, value in given.items():
        if value is not None and value != run.get(name):
            raise ValueError(f"{args.resume} holds a run with {name} = {run.get(name)!r}, "
                             f"not {value!r}: drop --{name.replace('_', '-')} to continue it")
    return run


def _add_field_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("your own field (instead of a preset)")
    group.add_argument("--field", default=None, metavar="FILE",
                       help=".npz with arrays fx, fy, x, y (a flow or force on a grid) or U, x, y "
                            "(a potential: f = -grad U)")
    group.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"),
                       help="start position (needed with --field)")
    group.add_argument("--target", type=float, nargs=2, metavar=("X", "Y"),
                       help="target centre (needed with --field)")
    group.add_argument("--radius", type=float, default=None,
                       help="target radius (default: --dt)")
    group.add_argument("--domain", type=float, nargs=4, metavar=("XMIN", "XMAX", "YMIN", "YMAX"),
                       help="the domain (default: the field's grid)")
    group.add_argument("--dt", type=float, default=0.1, help="time step (default 0.1)")
    group.add_argument("--resolution", type=int, nargs=2, metavar=("NX", "NY"),
                       help="observation cells (default: cells as wide as a step, dt v0)")
    group.add_argument("--max-steps", type=int, default=400,
                       help="episode limit in steps (default 400)")


def _field_options(args: argparse.Namespace) -> dict | None:
    """The --field options as a JSON-able dict (None without --field)."""
    if args.field is None:
        given = [name for name in ("start", "target", "radius", "domain", "resolution")
                 if getattr(args, name) is not None]
        if given:
            raise ValueError(f"--{given[0]} describes your own field: give --field FILE too")
        return None
    if getattr(args, "preset", None) is not None:
        raise ValueError("give a preset or --field FILE, not both")
    for name in ("start", "target"):
        if getattr(args, name) is None:
            raise ValueError(f"--field needs --{name} X Y")
    return {"file": args.field, "start": args.start, "target": args.target,
            "radius": args.radius, "domain": args.domain, "dt": args.dt,
            "resolution": args.resolution, "max_steps": args.max_steps}


def _field_env(options: dict):
    """The EnvParams of a --field run."""
    import numpy as np

    from apnjax import fields
    from apnjax.env import EnvParams

    field = fields.from_file(options["file"])
    lower = np.asarray(field.lower, dtype=float)
    nodes = np.asarray(field.values.shape[1:])
    upper = lower + np.asarray(field.spacing, dtype=float) * (nodes - 1)
    domain = options["domain"] or (lower[0], upper[0], lower[1], upper[1])
    dt = options["dt"]
    resolution = options["resolution"] or tuple(
        max(2, round((domain[2 * i + 1] - domain[2 * i]) / dt)) for i in range(2))
    return EnvParams(field=field, domain=tuple(float(v) for v in domain),
                     start=tuple(options["start"]), target=tuple(options["target"]),
                     target_radius=options["radius"] or dt, dt=dt,
                     resolution=tuple(resolution), max_steps=options["max_steps"])


def _train(args: argparse.Namespace) -> int:
    import dataclasses
    import json

    from apnjax import config, optimal, preset
    from apnjax.evaluation import format_kept, format_summary, summarize
    from apnjax.storage import atomic_write
    from apnjax.training import resume, train

    if args.resume:
        if args.checkpoint:
            raise ValueError("--resume continues writing checkpoints to its own folder: "
                             "drop --checkpoint")
        run = _resumed_run(args)
    else:
        own = _field_options(args)
        run = {"preset": None if own else args.preset or "linear-I",
               "recipe": args.recipe or "fast", "field": own,
               "updates": args.updates, "seeds": 4 if args.seeds is None else args.seeds,
               "key": 0 if args.key is None else args.key,
               "paper_reward": args.paper_reward, "polish": args.polish}
    changes = {}
    if run["updates"] is not None:  # learning curves every few updates, dividing the total
        changes = {"n_updates": run["updates"], "curve_every": math.gcd(run["updates"], 20)}
    if run.get("field"):
        env = dataclasses.replace(_field_env(run["field"]),
                                  charge_partial_step=not run["paper_reward"])
        name = f"field {run['field']['file']}"
        cfg = config.recipe(run["recipe"], env, **changes)
    else:
        chosen = preset(run["preset"])
        env = dataclasses.replace(chosen.env, charge_partial_step=not run["paper_reward"])
        name = f"preset {chosen.name}"
        cfg = config.recipe(run["recipe"], dataclasses.replace(chosen, env=env), **changes)
    try:
        reference = optimal.exact(env.field, env.start, env.target, v0=env.v0,
                                  radius=env.target_radius).time
    except (TypeError, RuntimeError):  # no closed-form optimum here: see `apnjax optimal`
        reference = None
    reward = "paper reward (whole steps)" if run["paper_reward"] else "reward per time used"
    polished = ""
    if run.get("polish"):
        from apnjax.polishing import check_polishable, polish_policies

        check_polishable(cfg.env)  # before anything compiles
        polished = ", then polished by exact flights (a local search)"
    print(f"{name}, {run['recipe']} recipe ({cfg.algorithm.name}), {run['seeds']} seeds, "
          f"{cfg.n_updates} updates, {reward}{polished}")
    on_curve = None
    if args.tensorboard:
        from apnjax.curve_log import tensorboard

        on_curve = tensorboard(args.tensorboard)
    if args.resume:
        result = resume(args.resume, progress=not args.quiet,
                        checkpoint_every=args.checkpoint_every, on_curve=on_curve)
    else:
        if args.checkpoint:
            from pathlib import Path

            from apnjax.storage import checkpoints

            # Nothing saved is overwritten: a folder with checkpoints is continued, not reused.
            if checkpoints(args.checkpoint):
                raise ValueError(f"{args.checkpoint} already holds checkpoints: continue them "
                                 f"with `apnjax train --resume {args.checkpoint}`")
            atomic_write(Path(args.checkpoint) / _RUN_FILE,
                         lambda name: Path(name).write_text(json.dumps(run)))
        elif args.checkpoint_every is not None:
            raise ValueError("--checkpoint-every needs --checkpoint DIR")
        result = train(cfg, seeds=run["seeds"], key=run["key"], progress=not args.quiet,
                       checkpoint_dir=args.checkpoint, checkpoint_every=args.checkpoint_every,
                       on_curve=on_curve)
    if on_curve is not None:
        on_curve.close()
    if run.get("polish"):
        result = polish_policies(result)
    print(format_summary(summarize(result, reference)))
    if not env.stochastic:  # one noisy flight would choose a lucky policy
        print(format_kept(summarize(result, reference, policy="best")))
    if reference is not None:
        steps = math.ceil(reference / env.dt)
        print(f"(a whole-step reward cannot tell arrivals within a step apart: its best is "
              f"{steps} steps, arrival in ({reference:.4f}, {steps * env.dt:.4f}])")
    if args.out:
        from pathlib import Path

        from apnjax.storage import RESULT_FILE, save, save_result

        if run.get("field"):
            path = Path(args.out) / Path(run["field"]["file"]).stem / RESULT_FILE
            save(result, path)
        else:
            path = save_result(result, args.out, run["preset"])
        print(f"saved to {path}")
    return 0


def _optimal(args: argparse.Namespace) -> int:
    import numpy as np

    from apnjax import preset
    from apnjax.optimal import reference as references
    from apnjax.storage import atomic_write

    own = _field_options(args)
    if own is None and args.preset is None:
        raise ValueError("name a preset or give --field FILE with --start and --target")
    params = _field_env(own) if own else preset(args.preset).env
    label = f"field {own['file']}" if own else f"preset {args.preset}"
    reference = references.optimal_reference(params, hj_grids=tuple(args.grid))
    status = "certified" if reference.certified else "NOT certified"
    if reference.certified and not reference.converged:
        status += f", not converged: graph {references.convergence_text(reference)}"
    print(f"{label}: T* = {reference.time:.6f} to the target ball of radius "
          f"{float(params.target_radius):g} ({reference.method}, {status})")
    if reference.note:
        print(reference.note)
    if args.out:
        atomic_write(args.out, lambda temporary: np.savetxt(
            temporary, np.asarray(reference.path), delimiter=",", header="x,y", comments=""))
        print(f"optimal path written to {args.out}")
    return 0


def _figure(args: argparse.Namespace) -> int:
    from pathlib import Path

    from apnjax.figures import figure, write_figure

    drawn = figure(args.name, args.runs)
    written = write_figure(drawn, Path(args.out) / args.name)
    print("wrote " + ", ".join(str(path) for path in written))
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from apnjax.reproduce import reproduce

    outcome = reproduce(args.out, quick=args.quick, seeds=args.seeds, progress=not args.quiet)
    print(f"results: {outcome.results_md}, {outcome.results_csv}; "
          f"{len(outcome.figures)} figure files; {outcome.seconds:.0f} s")
    return 0


def _parser() -> argparse.ArgumentParser:
    from apnjax import PRESETS, WORLDS
    from apnjax.config import RECIPES

    names = PRESETS + WORLDS

    parser = argparse.ArgumentParser(prog="apnjax", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command")

    demo = commands.add_parser("demo", help="roll out a constant heading in a preset")
    demo.add_argument("--preset", default="linear-I", choices=names,
                      help="the preset (default: linear-I)")
    demo.add_argument("--heading", type=float, default=72.0, help="heading in degrees")
    demo.set_defaults(run=_demo)

    learn = commands.add_parser("train", help="train seeds of a preset (the default command)")
    learn.add_argument("preset", nargs="?", default=None, choices=names,
                       help="the preset to train (default: linear-I)")
    learn.add_argument("--recipe", default=None, choices=tuple(RECIPES),
                       help="training recipe: paper (the paper's A2C at its training length) "
                            "or fast (PPO; the default)")
    learn.add_argument("--seeds", type=int, default=None, help="independent seeds (default: 4)")
    learn.add_argument("--updates", type=int, default=None,
                       help="number of updates (default: the recipe's)")
    learn.add_argument("--key", type=int, default=None, help="random seed (default: 0)")
    learn.add_argument("--paper-reward", action="store_true",
                       help="charge every step in full (the paper) instead of the time used")
    learn.add_argument("--polish", action="store_true",
                       help="polish the final and kept greedy paths by exact flights after "
                            "training (apnjax.polish: a local search, not learning)")
    learn.add_argument("--out", default=None,
                       help="runs directory: the result goes to OUT/PRESET/result.apnjax")
    learn.add_argument("--checkpoint", default=None, metavar="DIR",
                       help="write checkpoints to DIR (an empty or new folder); continue a "
                            "killed run with --resume DIR")
    learn.add_argument("--checkpoint-every", type=int, default=None, metavar="N",
                       help="updates between checkpoints (default: about a tenth of the run)")
    learn.add_argument("--resume", default=None, metavar="DIR",
                       help="continue the run checkpointed in DIR (its own options)")
    learn.add_argument("--tensorboard", default=None, metavar="DIR",
                       help="write the learning curves to TensorBoard event files in DIR "
                            "(needs tensorboardX)")
    learn.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_field_options(learn)
    learn.set_defaults(run=_train)

    best = commands.add_parser("optimal", help="the optimum of a preset or your field "
                               "(exact, or certified by flight)")
    best.add_argument("preset", nargs="?", default=None, choices=names,
                      help="the preset (or give --field)")
    _add_field_options(best)
    best.add_argument("--grid", type=int, nargs="+", default=[201],
                      help="HJ grid sizes for fields without a closed form")
    best.add_argument("--out", default=None, help="write the optimal path here (CSV)")
    best.set_defaults(run=_optimal)

    from apnjax.figures import FIGURES

    draw = commands.add_parser("figure", help="draw one of the paper's figures")
    draw.add_argument("name", choices=tuple(FIGURES), help="the figure, e.g. fig3a")
    draw.add_argument("--from", dest="runs", required=True,
                      help="runs directory written by `apnjax train --out` or `reproduce`")
    draw.add_argument("--out", default="figures", help="folder for the PNG and PDF")
    draw.set_defaults(run=_figure)

    again = commands.add_parser("reproduce", help="every figure and the results table")
    again.add_argument("--quick", action="store_true", help="a small version in minutes")
    again.add_argument("--out", default="apnjax-reproduction", help="output folder")
    again.add_argument("--seeds", type=int, default=None, help="seeds (default: the recipe's)")
    again.add_argument("--quiet", action="store_true", help="no progress bars")
    again.set_defaults(run=_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``apnjax`` command."""
    parser = _parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    # `apnjax [options]` is `apnjax train [options]`, the main job.
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["train", *argv]
    args = parser.parse_args(argv)
    if args.command == "demo" and not math.isfinite(args.heading):
        parser.error("--heading must be finite")
    if getattr(args, "seeds", None) is not None and args.seeds < 1:
        parser.error("--seeds must be >= 1")
    try:
        return args.run(args)
    except (ValueError, OSError) as error:
        print(f"apnjax {args.command}: {error}", file=sys.stderr)
        return 2
