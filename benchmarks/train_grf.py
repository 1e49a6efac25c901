"""Fast-recipe training on the alpha = 4 Gaussian random potentials, judged by flights.

For each preset: trains 20 seeds with the fast recipe (``config.fast``), flies every final
greedy action sequence again with 16x more substeps (``apnjax.evaluate``), and compares the
re-flown arrival times with the certified optimum (``apnjax.optimal.certified``). Prints the
seeds reaching in training and re-flown, the median re-flown time and its gap, the fastest
seed's gap (a learned time more than 0.5% below a certified optimum would be a defect of the
simulation), episodes and live agent-steps per second, and seconds.

    python benchmarks/train_grf.py [--presets grf4-I grf4-II] [--seeds 20] [--updates 800]
    python benchmarks/train_grf.py --presets taylor-green cylinder-detour   # any preset/world
    python benchmarks/train_grf.py --presets taylor-green --observation flow target  # senses
    python benchmarks/train_grf.py --presets taylor-green --observation flow target \
        --start-box 0 3 0 3 --unseen 64   # random starts, judged from starts never trained
    python benchmarks/train_grf.py --presets taylor-green --observation flow target \
        --start-box 0 3 0 3 --target-box 0 3 0 3 --unseen 4   # random targets: 16 x 4 pairs
    python benchmarks/train_grf.py --presets taylor-green double-gyre --figure docs  # paths
    python benchmarks/train_grf.py --speed-only   # episodes/s with substeps=1 vs resolved
    python benchmarks/train_grf.py --exploration  # where random and held headings go
    python benchmarks/train_grf.py --presets grf4-I --updates 4800 --anatomy docs
        # why seeds fail: each seed's sampled success, where its greedy path ends, whether
        # it is held at a point where v0 n + f = 0; all paths drawn over U and |f|
    python benchmarks/train_grf.py --presets grf4-I --load run.apnjax --anatomy docs
        # the same for a saved result, without training
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import apnjax
from apnjax import config, dynamics, env, optimal
from apnjax.evaluation import summarize


def _speed(name: str, seeds: int, updates: int) -> None:
    """Episodes/s and live agent-steps/s of a short run, unresolved (1 substep) vs resolved."""
    base = apnjax.preset(name).env
    warnings.simplefilter("ignore", env.UnresolvedFieldWarning)
    for substeps in (1, base.substeps):
        cfg = config.fast(dataclasses.replace(base, substeps=substeps), n_updates=updates,
                          curve_every=updates // 2)
        apnjax.train(cfg, seeds=seeds, progress=False, stop_after=cfg.curve_every)  # compiles
        result = apnjax.train(cfg, seeds=seeds, progress=False)
        summary = summarize(result)
        episodes = np.asarray(result.curves.episodes)[:, -1].sum()
        print(f"{name} substeps {substeps:>2}: {episodes / summary.seconds:8,.0f} episodes/s, "
              f"{summary.steps_per_second:10,.0f} live agent-steps/s ({seeds} seeds, "
              f"{updates} updates, {summary.seconds:.0f} s)")


def _held_headings(key, episodes: int, steps: int, n_headings: int, hold: float):
    """Action sequences of a random policy that keeps its last heading with probability
    ``hold`` at each step (else draws a uniform one): temporally correlated exploration."""
    fresh_key, hold_key = jax.random.split(key)
    fresh = jax.random.randint(fresh_key, (steps, episodes), 0, n_headings)
    keep = jax.random.uniform(hold_key, (steps, episodes)) < hold

    def one_step(last, drawn):
        action = jnp.where(drawn[1], last, drawn[0])
        return action, action

    _, actions = jax.lax.scan(one_step, fresh[0], (fresh, keep))
    return actions.T.astype(jnp.int32)


def _exploration(name: str, episodes: int = 500) -> None:
    """Where unguided swimmers end: the uniform random policy, random policies that hold
    their heading, every constant heading; and from how much of the domain the target can
    be reached within the episode limit at all (first-order HJ's time-to-reach map)."""
    params = apnjax.preset(name).env

    def random_episode(key):
        return env.rollout(key, params, lambda k, obs: jax.random.randint(k, (), 0,
                                                                          params.n_headings))

    def constant_heading(heading):
        return env.rollout(jax.random.key(1), params, lambda k, obs: heading)

    runs = jax.jit(jax.vmap(random_episode))(jax.random.split(jax.random.key(0), episodes))
    positions = np.asarray(runs.positions)
    last = positions[:, -50:]
    wander = np.linalg.norm(last - last.mean(axis=1, keepdims=True), axis=-1).max(axis=1)
    fixed = jax.jit(jax.vmap(constant_heading))(jnp.arange(params.n_headings, dtype=jnp.int32))
    ends = positions[:, -1]
    print(f"{name}, random policy ({episodes} episodes): {np.mean(np.asarray(runs.arrived)):.1%} "
          f"arrive, {np.mean(np.asarray(runs.length) == params.max_steps):.1%} time out, end at "
          f"{ends.mean(axis=0).round(2)} (spread {ends.std(axis=0).round(2)}), "
          f"median move over the last 50 steps {np.median(wander):.2f}; constant headings: "
          f"{int(np.sum(np.asarray(fixed.arrived)))} of {params.n_headings} arrive, "
          f"{int(np.sum(np.asarray(fixed.left_domain)))} leave")
    fly = jax.jit(jax.vmap(lambda actions: env.replay(params, actions)))
    for hold in (0.5, 0.8, 0.9, 0.95, 0.98):
        held = fly(_held_headings(jax.random.key(2), 4 * episodes, params.max_steps,
                                  params.n_headings, hold))
        print(f"  holding the heading with probability {hold} (mean run "
              f"{1 / (1 - hold):.0f} steps, {4 * episodes} episodes): "
              f"{np.mean(np.asarray(held.arrived)):.2%} arrive, "
              f"{np.mean(np.asarray(held.left_domain)):.1%} leave")
    limit = params.max_steps * float(params.dt)
    reach = optimal.hj(params.field, params.domain, params.start, params.target,
                       radius=float(params.target_radius), accuracy="low", max_time=limit)
    times = np.asarray(reach.arrival_times)
    # The map's times are the grid's claims, not flown paths (at the start it claims more
    # than the certified optimum on grf4-I): a measure of reachability, not of times.
    print(f"  first-order HJ's map (201^2 nodes, claimed, not flown) reaches the target within "
          f"{limit / 4:.0f} / {limit / 2:.0f} time units from {np.mean(times <= limit / 4):.0%} "
          f"/ {np.mean(times <= limit / 2):.0%} of the domain (from the start: {reach.time:.2f})")


def _unseen(result, params, count: int, targets: int = 1) -> None:
    """Greedy flights from ``count`` random starts (drawn apart from training's), to the
    environment's target or, with ``targets`` > 1, to that many random targets (``count``
    starts each), judged by the time-to-reach map of HJ's front from each target (a claim
    of the grid, to 0.1% on smooth flows; a re-flown learned time below it would be the
    grid's error)."""
    from scipy.interpolate import RegularGridInterpolator

    from apnjax import obstacles as shapes

    rng = np.random.default_rng(12345)
    radius = float(params.target_radius)

    def draw(box, clearance, n):
        lower, upper = np.array([box[0], box[2]]), np.array([box[1], box[3]])
        points = lower + rng.uniform(size=(8 * n, 2)) * (upper - lower)
        if params.obstacles:
            points = points[np.asarray(shapes.signed_distance(params.obstacles, points))
                            > clearance]
        return points

    if targets > 1:
        goals = draw(params.target_box or params.domain, 2 * radius, targets)[:targets]
    else:
        goals = np.asarray(params.target, np.float64)[None]
    starts_by_goal = []
    for goal in goals:
        points = draw(params.domain, 0.1, count)
        starts_by_goal.append(points[np.linalg.norm(points - goal, axis=1) > 3 * radius][:count])
    starts = np.concatenate(starts_by_goal)
    paired = np.concatenate([np.broadcast_to(goal, points.shape)
                             for goal, points in zip(goals, starts_by_goal, strict=True)])
    away = apnjax.evaluation.from_starts(result, starts,
                                         targets=paired if targets > 1 else None)
    optimum = []
    for goal, points in zip(goals, starts_by_goal, strict=True):
        reach = optimal.hj(params.field, params.domain, points[0], tuple(goal), radius=radius,
                           obstacles=params.obstacles, front="target",
                           max_time=params.max_steps * float(params.dt))
        times = np.where(np.isfinite(reach.arrival_times), reach.arrival_times, np.nan)
        optimum.append(RegularGridInterpolator((reach.x, reach.y), times)(points))
    optimum = np.concatenate(optimum)
    reflown = away.reflown_time
    gaps = reflown / optimum[None, :] - 1.0
    arrived = np.isfinite(reflown)
    what = (f"{len(starts)} unseen (start, target) pairs ({len(goals)} targets)" if targets > 1
            else f"{len(starts)} unseen starts")
    print(f"  from {what}: {arrived.mean():.1%} of (seed, start) flights "
          f"arrive re-flown; median gap to HJ's map {100 * np.nanmedian(gaps[arrived]):+.1f}% "
          f"(quartiles {100 * np.nanpercentile(gaps[arrived], 25):+.1f}% / "
          f"{100 * np.nanpercentile(gaps[arrived], 75):+.1f}%); best seed arrives from "
          f"{arrived.mean(axis=1).max():.0%} of them")


def _draw(params, judged, best, stem: str, title: str) -> None:
    """The three fastest seeds' re-flown paths over the field, with the certified optimum."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from apnjax import figures, plot

    times = np.asarray(judged.reflown_time, dtype=np.float64)
    order = [i for i in np.argsort(times)[:3] if np.isfinite(times[i])]
    paths = [np.asarray(judged.reflown.positions[i])[: int(judged.reflown.length[i]) + 1]
             for i in order]
    figure, ax = plt.subplots(figsize=(4.8, 4.2))
    plot.trajectories(params.field, params.domain, paths, params.start, params.target,
                      target_radius=float(params.target_radius), optimal_path=best.path,
                      labels=[f"seed {i}: {times[i]:.3f}" for i in order], ax=ax)
    moment = "" if params.field.steady else ", the flow at t = 0"
    ax.set_title(f"{title} (T* = {best.time:.3f}{moment})", fontsize=9)
    figure.tight_layout()
    print(f"  figure: {figures.write_figure(figure, stem, formats=('png',))[0]}")


def _held(params, path: np.ndarray, last_action: int, steps: int = 20) -> bool:
    """Whether a greedy path ends at rest at a point where its held heading balances the
    force (v0 n + f = 0 within 1e-2): a stable fixed point of the held heading."""
    if len(path) <= steps or np.linalg.norm(path[-1] - path[-1 - steps]) > 1e-4:
        return False
    heading = float(env.heading_of(last_action, params))
    force = np.asarray(dynamics.drift(params.field, jnp.asarray(path[-1], jnp.float32)))
    return bool(np.hypot(*(params.v0 * np.array([np.cos(heading), np.sin(heading)]) + force))
                < 1e-2)


def _anatomy(result, params, judged, best, stem: str) -> None:
    """Per seed: the re-flown time, the sampled success of its last 10 curve points, where
    its greedy path ends and whether it is held there, the greedy heading's probability in
    the cell it ends in; then every seed's path over the potential and over |f| / v0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from apnjax import figures, plot
    from apnjax.agents import cell_batch

    times = np.asarray(judged.reflown_time, dtype=np.float64)
    positions = np.asarray(judged.reflown.positions)
    lengths = np.asarray(judged.reflown.length)
    actions = np.asarray(judged.reflown.actions)
    success = np.asarray(result.curves.success_rate)[:, -10:].mean(axis=1)
    actor = cell_batch.networks_for(result.config).actor
    print("| seed | re-flown T | gap | sampled success (last 10 points) | greedy path ends at | "
          "held where v0 n + f = 0 | p(greedy heading) where a failing path ends |")
    print("|---|---|---|---|---|---|---|")
    paths, held = [], []
    for seed in range(len(times)):
        path = positions[seed, : int(lengths[seed]) + 1]
        seed_params = jax.tree.map(lambda leaf, s=seed: leaf[s], result.state.actor.params)
        cell = env.cell_index(jnp.asarray(path[-1], jnp.float32), params)
        probabilities = jax.nn.softmax(actor.apply(seed_params, cell[None]))[0]
        seed_held = not np.isfinite(times[seed]) and _held(
            params, path, int(actions[seed, int(lengths[seed]) - 1]))
        paths.append(path)
        held.append(seed_held)
        gap = f"{100 * (times[seed] / best.time - 1):+.1f}%" if np.isfinite(times[seed]) else "-"
        print(f"| {seed} | {times[seed]:.3f} | {gap} | {success[seed]:.1%} | "
              f"({path[-1][0]:.2f}, {path[-1][1]:.2f}) | {'yes' if seed_held else 'no'} | "
              f"{'-' if np.isfinite(times[seed]) else f'{float(probabilities.max()):.2f}'} |")
    figure, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, quantity in zip(axes, ("potential", "speed"), strict=True):
        x, y, values = plot.field_background(params.field, params.domain, quantity=quantity,
                                             n=300)
        image = ax.imshow(values, origin="lower", extent=params.domain,
                          cmap="viridis" if quantity == "potential" else "magma",
                          vmax=None if quantity == "potential" else 2.0)
        figure.colorbar(image, ax=ax, shrink=0.8,
                        label="U" if quantity == "potential" else "|f| / v0")
        if quantity == "speed":
            ax.contour(x, y, values, levels=[1.0], colors="white", linewidths=0.5)
        for seed, path in enumerate(paths):
            arrived = np.isfinite(times[seed])
            ax.plot(path[:, 0], path[:, 1], color="tab:cyan" if arrived else "tab:red", lw=0.9)
            if held[seed]:
                ax.plot(*path[-1], "x", color="red", ms=7)
        ax.plot(best.path[:, 0], best.path[:, 1], "--", color="white", lw=1.4)
        ax.add_patch(plt.Circle(tuple(np.asarray(params.target)),
                                float(params.target_radius), color="white", fill=False))
        ax.set(aspect="equal", xlabel="$x$", ylabel="$y$")
    arrived = int(np.isfinite(times).sum())
    axes[0].set_title(f"{len(times)} seeds: {arrived} arrive (cyan), {len(times) - arrived} "
                      "do not (red); dashed: certified", fontsize=9)
    axes[1].set_title("|f| / v0 (white: |f| = v0); x: a greedy path held at v0 n + f = 0",
                      fontsize=9)
    figure.tight_layout()
    print(f"  figure: {figures.write_figure(figure, stem, formats=('png',), dpi=80)[0]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["grf4-I", "grf4-II"])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--updates", type=int, default=800)
    parser.add_argument("--exploring-starts", type=float, default=0.0)
    parser.add_argument("--speed-only", action="store_true")
    parser.add_argument("--exploration", action="store_true")
    parser.add_argument("--observation", nargs="+", default=["cell"],
                        help="what the agent sees (EnvParams.observation), e.g. flow target")
    parser.add_argument("--start-box", nargs=4, type=float, default=None,
                        help="train from random starts in this box (EnvParams.start_box)")
    parser.add_argument("--target-box", nargs=4, type=float, default=None,
                        help="train towards random targets in this box (EnvParams.target_box; "
                             "the observation must hold 'target')")
    parser.add_argument("--unseen-targets", type=int, default=16,
                        help="with --target-box: the random targets of the unseen flights "
                             "(--unseen starts each)")
    parser.add_argument("--figure", default=None,
                        help="draw the three fastest seeds' re-flown paths over the field into "
                             "this folder (PRESET[_SENSES].png)")
    parser.add_argument("--anatomy", default=None,
                        help="print each seed's outcome and why, and draw every seed's path "
                             "over U and |f| into this folder (PRESET_anatomy.png)")
    parser.add_argument("--load", default=None,
                        help="judge this saved result (apnjax.save) instead of training; one "
                             "preset")
    parser.add_argument("--unseen", type=int, default=0,
                        help="also fly every seed from this many random starts (steady "
                             "fields), judged by HJ's time-to-reach map")
    args = parser.parse_args()
    if args.load and len(args.presets) != 1:
        parser.error("--load judges one saved result: name its one preset with --presets")
    print(f"jax {jax.__version__}, devices {jax.devices()}, {os.cpu_count()} CPUs")
    if args.exploration:
        for name in args.presets:
            _exploration(name)
        return
    if args.speed_only:
        for name in args.presets:
            _speed(name, args.seeds, 40)
        return
    observation = tuple(args.observation)
    print(f"observation: {', '.join(observation)}")
    print("| preset | reaching (training / re-flown) | median re-flown T | certified T* | gap | "
          "fastest seed's gap | episodes / seed | live agent-steps/s | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.presets:
        params = dataclasses.replace(apnjax.preset(name).env, observation=observation,
                                     start_box=None if args.start_box is None
                                     else tuple(args.start_box),
                                     target_box=None if args.target_box is None
                                     else tuple(args.target_box))
        loaded = apnjax.load(args.load) if args.load else None
        if loaded is not None:
            params = loaded.config.env  # judged in the environment it was trained in
        best = optimal.certified(params.field, params.domain, params.start, params.target,
                                 radius=float(params.target_radius), obstacles=params.obstacles)
        cfg = config.fast(params, n_updates=args.updates, curve_every=20,
                          exploring_starts=args.exploring_starts)
        started = time.perf_counter()
        senses = "" if observation == ("cell",) else "_" + "-".join(observation)
        if loaded is not None:
            result = loaded
        else:
            result = apnjax.train(cfg, seeds=args.seeds, progress=False)
            apnjax.save(result, f"train_grf_{name}{senses}.apnjax")
        seconds = time.perf_counter() - started
        seeds = int(np.asarray(result.curves.update).shape[0])
        judged = apnjax.evaluate(result, reference=(best.time, best.path))
        reflown = np.asarray(judged.reflown_time, dtype=np.float64)
        arrived = reflown[np.isfinite(reflown)]
        median = float(np.median(reflown))
        gap = f"{100 * (median / best.time - 1):+.1f}%" if np.isfinite(median) else "-"
        fastest = f"{100 * (arrived.min() / best.time - 1):+.1f}%" if arrived.size else "-"
        mark = "" if best.converged else " (not converged)"
        summary = summarize(result)
        print(f"| {name} | {int(np.sum(np.asarray(judged.reached)))}/{seeds} / "
              f"{arrived.size}/{seeds} | {median:.3f} | {best.time:.3f}{mark} | {gap} | "
              f"{fastest} | {summary.episodes:,.0f} | {summary.steps_per_second:,.0f} | "
              f"{seconds:.0f} |")
        if args.figure:
            _draw(params, judged, best, f"{args.figure}/{name}{senses}",
                  f"{name}, {', '.join(observation)}")
        if args.anatomy:
            _anatomy(result, params, judged, best, f"{args.anatomy}/{name}_anatomy")
        if args.unseen:
            _unseen(result, params, args.unseen,
                    args.unseen_targets if args.target_box is not None else 1)


if __name__ == "__main__":
    main()
