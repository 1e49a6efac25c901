"""Time to the optimum with the greedy polish: the fast recipe trained for a given length, then
``apnjax.polish`` (coordinate descent on the greedy cell table with exact flights), wall-clock
from the start of the process's training, compilation included.

    python benchmarks/polish.py                         # linear-I, 20 seeds, 1,000 updates
    python benchmarks/polish.py --updates 1600 --json out.json
    python benchmarks/polish.py --preset shear-II --reward paper
    python benchmarks/polish.py --moves turn --max-offset 3 --no-inherit   # session 38's
    python benchmarks/polish.py --one-call     # polishing.polish_policies(train(cfg)), timed

The recipe is ``time_to_optimum.RECIPE`` (PPO, Monte-Carlo advantages, the learning rate
decaying to 5% over the run) with ``n_updates`` replaced, on the preset's environment with the
reward per time (``--reward time``: ``charge_partial_step=True``) or the paper's whole steps.
Both the final and the kept (``best``) policies are polished; their greedy paths are flown
again at 16x the substeps against the exact ball optimum. One length a process, so that each
row pays its own compilation. ``--one-call`` times ``polishing.polish_policies(train(cfg))``
instead (both policies at the polish's defaults, as ``apnjax train --polish`` runs them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

import apnjax
from apnjax import config, optimal, preset

sys.path.insert(0, str(Path(__file__).resolve().parent))
from time_to_optimum import RECIPE  # noqa: E402

TOLERANCE = 0.005


def _gaps(evaluation) -> tuple[int, float, float, int]:
    """(arriving, median gap, best gap, within TOLERANCE) of re-flown greedy paths."""
    gap = np.asarray(evaluation.relative_time_gap, np.float64)
    gap = np.where(np.asarray(evaluation.reflown_reached), gap, np.inf)
    return (int(np.isfinite(gap).sum()), float(np.median(gap)), float(gap.min()),
            int((gap <= TOLERANCE).sum()))


def _line(label: str, figures: tuple) -> str:
    arriving, median, best, within = figures
    return (f"{label}: {arriving} arrive, median {100 * median:+.3f}%, best {100 * best:+.3f}%, "
            f"{within} within {100 * TOLERANCE:g}%")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="linear-I",
                        choices=("linear-I", "linear-II", "shear-I", "shear-II"))
    parser.add_argument("--reward", default="time", choices=("time", "paper"))
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--key", type=int, default=0)
    parser.add_argument("--max-offset", type=int, default=2)
    parser.add_argument("--moves", nargs="+", default=list(apnjax.polishing.MOVES),
                        choices=apnjax.polishing.MOVES)
    parser.add_argument("--no-inherit", action="store_true",
                        help="new cells keep the trained headings")
    parser.add_argument("--one-call", action="store_true",
                        help="time polishing.polish_policies(train(cfg)): both policies, the "
                        "polish's defaults")
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args()
    searched = ("max_offset", "moves", "no_inherit")
    if args.one_call and any(getattr(args, name) != parser.get_default(name)
                             for name in searched):
        parser.error("--one-call polishes at the polish's defaults: drop --max-offset, "
                     "--moves and --no-inherit")

    env = dataclasses.replace(preset(args.preset).env,
                              charge_partial_step=args.reward == "time")
    reference = optimal.exact(env.field, env.start, env.target, v0=env.v0,
                              radius=env.target_radius)
    cfg = config.fast(env, **{**RECIPE, "n_updates": args.updates})
    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs")
    print(f"{args.preset}, reward {args.reward}, {args.seeds} seeds, key {args.key}, "
          f"{args.updates} updates of config.fast(env, **{RECIPE} | n_updates); T* = "
          f"{reference.time:.6f}")

    figures = dict(preset=args.preset, reward=args.reward, seeds=args.seeds, key=args.key,
                   updates=args.updates, recipe=RECIPE, reference_time=float(reference.time),
                   jax=jax.__version__, cpu_count=os.cpu_count())
    if args.one_call:
        _one_call(cfg, args, reference, figures)
        return
    started = time.perf_counter()
    result = apnjax.train(cfg, seeds=args.seeds, key=args.key, progress=False)
    jax.block_until_ready(result.greedy.time)
    trained = time.perf_counter() - started
    figures.update(max_offset=args.max_offset, moves=args.moves, inherit=not args.no_inherit,
                   train_seconds=trained)
    print(f"trained in {trained:.1f} s (compilation included)")
    for policy in ("final", "best"):
        before = _gaps(apnjax.evaluate(result, reference=reference, policy=policy))
        begun = time.perf_counter()
        polished = apnjax.polish(result, policy=policy, max_offset=args.max_offset,
                                 moves=tuple(args.moves), inherit=not args.no_inherit)
        jax.block_until_ready(polished.table)
        seconds = time.perf_counter() - begun
        after = _gaps(apnjax.evaluate(polished.result, reference=reference, policy=policy))
        print(_line(f"{policy} policies, trained", before))
        print(_line(f"{policy} policies, polished", after) +
              f"; polish {seconds:.1f} s (compilation included), "
              f"{trained + seconds:.1f} s from the start; rounds per seed "
              f"{np.asarray(polished.rounds).tolist()}")
        figures[policy] = dict(trained=before, polished=after, polish_seconds=seconds,
                               rounds=np.asarray(polished.rounds).tolist(),
                               changed=np.asarray(polished.changed).tolist())
    _write(figures, args.json)


def _one_call(cfg, args, reference, figures: dict) -> None:
    started = time.perf_counter()
    result = apnjax.polishing.polish_policies(
        apnjax.train(cfg, seeds=args.seeds, key=args.key, progress=False))
    jax.block_until_ready(result)
    seconds = time.perf_counter() - started
    figures.update(one_call=True, seconds=seconds,
                   train_seconds=float(result.wall_seconds[-1]))
    print(f"polish_policies(train(...)): {seconds:.1f} s from the call (compilation "
          f"included), of which training {result.wall_seconds[-1]:.1f} s")
    for policy in ("final", "best"):
        figures[policy] = dict(polished=_gaps(apnjax.evaluate(result, reference=reference,
                                                              policy=policy)))
        print(_line(f"{policy} policies, polished", figures[policy]["polished"]))
    _write(figures, args.json)


def _write(figures: dict, path) -> None:
    if path:
        with open(path, "w") as handle:
            json.dump(figures, handle, indent=2)


if __name__ == "__main__":
    main()
