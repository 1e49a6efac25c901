"""Screens what the paper left unstated for its A2C (paper mode) on linear-I and shear-II.

Issue 11, section 1. Paper mode (SI Algorithm 1: 10 complete episodes per update,
Monte-Carlo returns, advantage Q - V, Adam 1e-4 / 2e-4, actor 250-50, critic one hidden
unit per cell) is run for a reduced number of updates, 4 seeds per choice, over

* ``faithful``: the unknowns the paper leaves open: the episode limit ``max_steps`` (static:
  one compilation per value), a time-out penalty equal to the boundary's
  (``timeout_penalty_multiplier`` 1) or none (0), and the discount; every (penalty,
  discount) pair of one ``max_steps`` runs in one compiled ``apnjax.sweep``;
* ``departures``: one faithful base choice plus, each named as one departure, exploring
  starts (0.5, 1.0), an entropy bonus and a 10x learning rate, and exploring starts 0.5
  with the 10x learning rate together (one sweep);
* ``rates``: the preset's paper recipe as it stands (``config.paper(preset)``: deferred rows,
  the preset's ``max_steps``, discount 0.99, a time-out charged like leaving) with both
  learning rates scaled by each of ``--rate-factors`` and an entropy bonus of each of
  ``--entropies`` (factor 1 with no entropy is the paper's own, anything else a departure),
  all in one sweep; each seed's final greedy path is also flown again at 16x the substeps
  (``--row-updates`` does not apply: the recipe's deferred rows are dense Adam).

No reward shaping. For each choice it prints: the seeds whose final greedy path arrives,
their median arrival time and its gap to the exact ball optimum T*, how many seeds' greedy
paths ever arrived and the (median) episode count per seed of the first greedy arrival, the
sampled success rate and mean episode length over the last curve interval, and the sweep's
wall-clock (shared by every choice in it; compilation included).

    python benchmarks/paper_screen.py --stage faithful --presets linear-I --updates 1000
    python benchmarks/paper_screen.py --stage departures --presets linear-I \
        --base-max-steps 500 --base-discount 0.99 --base-timeout 1
    python benchmarks/paper_screen.py --stage rates --presets linear-I --updates 1300 \
        --curve-every 260 --rate-factors 30 100

Cell tables use row Adam for speed (``--row-updates``: ``lazy`` by default, the screen's
setting; ``deferred`` is dense Adam as PyTorch runs it, at the cost of the visited rows;
``dense`` computes that over the whole table, about 3x slower per update).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time

import jax
import numpy as np

import apnjax
from apnjax import config, optimal


def _exact(env):
    return optimal.exact(env.field, env.start, env.target, v0=env.v0, radius=env.target_radius)


def _reference(env) -> float:
    return float(_exact(env).time)


def _row(label: str, result, reference: float, seconds: float) -> dict:
    curves = jax.tree.map(np.asarray, result.curves)
    times = curves.greedy_time  # (seeds, points)
    final = times[:, -1]
    arrived = np.isfinite(final)
    ever = np.isfinite(times).any(axis=1)
    first = [float(curves.episodes[s, np.argmax(np.isfinite(times[s]))])
             for s in range(times.shape[0]) if ever[s]]
    median = float(np.median(final[arrived])) if arrived.any() else float("nan")
    return dict(
        label=label, seeds=int(times.shape[0]), reached=int(arrived.sum()),
        median_time=median, gap=(median - reference) / reference if arrived.any() else None,
        ever=int(ever.sum()), first_episodes=float(np.median(first)) if first else None,
        success=float(np.nanmean(curves.success_rate[:, -1])),
        length=float(np.nanmean(curves.mean_length[:, -1])),
        episodes=float(curves.episodes[:, -1].mean()), seconds=seconds,
    )


def _sweep(cfg, seeds: int, key: int, **values):
    started = time.perf_counter()
    results = apnjax.sweep(cfg, seeds=seeds, key=key, progress=False, **values)
    jax.block_until_ready(results[-1].greedy.arrived)
    seconds = time.perf_counter() - started
    wall = np.asarray(results[0].wall_seconds)
    points = len(wall)
    rate = (points - 1) / (wall[-1] - wall[0]) if points > 1 else float("nan")
    quarters = np.round(wall[[0, points // 4, points // 2, 3 * points // 4, -1]]).tolist()
    print(f"(sweep of {len(results)} choices x {seeds} seeds: {seconds:.0f} s, first curve point "
          f"(compilation) at {wall[0]:.0f} s, then {rate * cfg.curve_every:.1f} updates/s; "
          f"seconds at each quarter: {quarters})",
          flush=True)
    return results, seconds


def _base(preset, max_steps: int, updates: int, curve_every: int, **changes):
    env = dataclasses.replace(preset.env, max_steps=max_steps)
    return config.paper(env, n_updates=updates, curve_every=curve_every,
                        **changes)


def faithful(preset, reference, args) -> list[dict]:
    rows = []
    pairs = [(t, d) for t in args.timeouts for d in args.discounts]
    for max_steps in args.max_steps or [preset.env.max_steps]:
        cfg = _base(preset, max_steps, args.updates, args.curve_every,
                    row_updates=args.row_updates,
                    actor_lr=1e-4 * args.faithful_lr_factor,
                    critic_lr=2e-4 * args.faithful_lr_factor)
        results, seconds = _sweep(cfg, args.seeds, args.key,
                                  timeout_penalty_multiplier=[t for t, _ in pairs],
                                  discount=[d for _, d in pairs])
        for (t, d), result in zip(pairs, results, strict=True):
            label = f"max_steps {max_steps}, time-out penalty x{t:g}, discount {d:g}"
            if args.faithful_lr_factor != 1:
                label += f", learning rates x{args.faithful_lr_factor:g} (departure)"
            rows.append(_row(label, result, reference, seconds))
            _print_rows(rows[-1:], header=len(rows) == 1)
    return rows


def departures(preset, reference, args) -> list[dict]:
    max_steps = args.base_max_steps or preset.env.max_steps
    base = dict(discount=args.base_discount, timeout_penalty_multiplier=args.base_timeout)
    lr = args.lr_factor
    choices = [
        ("base (faithful)", {}),
        ("+ exploring starts 0.5", dict(exploring_starts=0.5)),
        ("+ exploring starts 1.0", dict(exploring_starts=1.0)),
        (f"+ entropy bonus {args.entropy:g}", dict(entropy_coef=args.entropy)),
        (f"+ learning rates x{lr:g}", dict(actor_lr=1e-4 * lr, critic_lr=2e-4 * lr)),
        (f"+ exploring starts 0.5 and learning rates x{lr:g} (two departures)",
         dict(exploring_starts=0.5, actor_lr=1e-4 * lr, critic_lr=2e-4 * lr)),
    ]
    names = ("exploring_starts", "entropy_coef", "actor_lr", "critic_lr", *base)
    defaults = dict(exploring_starts=0.0, entropy_coef=0.0, actor_lr=1e-4, critic_lr=2e-4,
                    **base)
    values = {n: [change.get(n, defaults[n]) for _, change in choices] for n in names}
    cfg = _base(preset, max_steps, args.updates, args.curve_every,
                row_updates=args.row_updates)
    results, seconds = _sweep(cfg, args.seeds, args.key, **values)
    prefix = (f"max_steps {max_steps}, time-out x{args.base_timeout:g}, "
              f"discount {args.base_discount:g}: ")
    rows = [_row(prefix + label, r, reference, seconds)
            for (label, _), r in zip(choices, results, strict=True)]
    _print_rows(rows)
    return rows


def rates(preset, reference, args) -> list[dict]:
    choices = [(f, e) for e in args.entropies for f in args.rate_factors]
    cfg = config.paper(preset, n_updates=args.updates, curve_every=args.curve_every)
    results, seconds = _sweep(cfg, args.seeds, args.key,
                              actor_lr=[1e-4 * f for f, _ in choices],
                              critic_lr=[2e-4 * f for f, _ in choices],
                              entropy_coef=[e for _, e in choices])
    exact, rows = _exact(preset.env), []
    for (factor, entropy), result in zip(choices, results, strict=True):
        label = f"learning rates x{factor:g}" + (f", entropy bonus {entropy:g}" if entropy else "")
        label += " (the paper's)" if factor == 1 and not entropy else " (departure)"
        row = _row(label, result, reference, seconds)
        flown = apnjax.evaluate(result, reference=exact)
        row["reflown_gaps"] = [float(g) for g in np.asarray(flown.relative_time_gap)]
        rows.append(row)
    _print_rows(rows)
    for row in rows:
        print(f"{row['label']}: re-flown gaps {np.round(100 * np.array(row['reflown_gaps']), 2)}%")
    return rows


def _fmt(value, spec: str, none: str = "—") -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return none
    return format(value, spec)


def _print_rows(rows: list[dict], header: bool = True) -> None:
    if header:
        print("| choice | greedy arrive (final) | median T | gap | ever arrived | "
              "first greedy arrival: episodes / seed | sampled success (end) | "
              "mean length (end) | sweep s |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        gap = None if r["gap"] is None else 100 * r["gap"]
        print(f"| {r['label']} | {r['reached']}/{r['seeds']} | {_fmt(r['median_time'], '.4f')} "
              f"| {_fmt(gap, '+.2f')}{'%' if gap is not None else ''} | {r['ever']}/{r['seeds']} "
              f"| {_fmt(r['first_episodes'], ',.0f')} | {100 * r['success']:.1f}% "
              f"| {r['length']:.1f} | {r['seconds']:.0f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["linear-I", "shear-II"])
    parser.add_argument("--stage", choices=("faithful", "departures", "rates"),
                        default="faithful")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--key", type=int, default=0)
    parser.add_argument("--updates", type=int, default=1000, help="updates of 10 episodes")
    parser.add_argument("--curve-every", type=int, default=50)
    parser.add_argument("--max-steps", type=int, nargs="*", default=None,
                        help="episode limits (default: the preset's)")
    parser.add_argument("--timeouts", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--discounts", type=float, nargs="+", default=[0.9, 0.97, 0.99, 1.0])
    parser.add_argument("--base-max-steps", type=int, default=None)
    parser.add_argument("--base-discount", type=float, default=0.99)
    parser.add_argument("--base-timeout", type=float, default=1.0)
    parser.add_argument("--entropy", type=float, default=0.01)
    parser.add_argument("--lr-factor", type=float, default=10.0,
                        help="departures stage: the larger learning rates' factor")
    parser.add_argument("--faithful-lr-factor", type=float, default=1.0,
                        help="faithful stage: scale both learning rates (1: the paper's)")
    parser.add_argument("--rate-factors", type=float, nargs="+", default=[1.0, 3.0, 10.0, 30.0],
                        help="rates stage: factors of both learning rates")
    parser.add_argument("--entropies", type=float, nargs="+", default=[0.0],
                        help="rates stage: entropy bonuses")
    parser.add_argument("--row-updates", choices=("lazy", "deferred", "dense"), default="lazy")
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args()

    print(f"jax {jax.__version__} on {jax.default_backend()}, {os.cpu_count()} CPUs "
          f"({platform.machine()}), {args.seeds} seeds, {args.updates} updates x 10 episodes, "
          f"stage {args.stage}")
    everything = {}
    started = time.perf_counter()
    for name in args.presets:
        preset = apnjax.preset(name)
        reference = _reference(preset.env)
        print(f"\n### {name}: T* = {reference:.4f}, preset max_steps {preset.env.max_steps}\n")
        run = dict(faithful=faithful, departures=departures, rates=rates)[args.stage]
        everything[name] = dict(reference=reference, rows=run(preset, reference, args))
    print(f"\ntotal {time.perf_counter() - started:.0f} s")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(dict(args=vars(args), jax=jax.__version__, cpus=os.cpu_count(),
                           presets=everything), handle, indent=1)


if __name__ == "__main__":
    main()
