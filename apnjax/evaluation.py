"""Greedy evaluation of trained policies: arrival, exact travel time, path, and how far the
path is from a reference (optimal) one.

The greedy policy takes one heading in every cell, read from its policy by
``TrainConfig.greedy``: the most probable one (``"mode"``, the config's default) or the one
nearest the policy's mean direction (``"mean"``, both recipes'). It is deterministic, so
one rollout in the environment (with its exact in-step arrival time) measures it; it lags the
stochastic policy that was trained, which is why learning curves report it separately. The
comparison with a reference is ``apnjax.optimal.optimality_gap``, applied to every seed.

A time counts only if a path truly flown in the true field achieves it: ``evaluate`` flies
every greedy action sequence again, open loop, with ``refinement`` times more integrator
substeps than the environment takes (``refly``), and judges the re-flown path. An
environment that resolves its field (the default ``substeps=None``) gives the same arrival to
about 1e-4; one that does not shows it here as re-flown paths that miss the target.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import numpy as np

from apnjax import _checks
from apnjax import env as environment
from apnjax.agents import cell_batch, networks
from apnjax.config import GREEDY_RULES, TrainConfig, as_config
from apnjax.env import Trajectory
from apnjax.optimal.gap import optimality_gap
from apnjax.training import POLICIES, TrainResult

Array = jax.Array


class Evaluation(NamedTuple):
    """The greedy rollout of one policy (leading axes: those of the evaluated parameters).

    Attributes:
        reached: whether the path enters the target ball.
        arrival_time: the exact time it does (inf if it does not).
        steps: environment steps taken.
        left_domain: whether it left the domain.
        path: (max_steps + 1, 2) positions after 0, 1, ... steps, held at the last one.
        trajectory: the full ``apnjax.env.Trajectory`` of the rollout.
        reflown_reached: whether the same actions, flown again with ``refinement`` times
            more substeps, reach the target within the same number of steps.
        reflown_time: the re-flown arrival time (inf if it does not arrive).
        reflown: the re-flown ``Trajectory``.
        relative_time_gap: (T - T*) / T* of the re-flown time against the reference (inf if
            the re-flown path does not arrive; nan without a reference).
        mean_distance: mean distance of the re-flown path to the reference path, over its
            arc length (nan without a reference).
        max_distance: the largest distance of the re-flown path to the reference path (nan
            without).
        mean_arrival_time: the greedy policy's mean arrival time over ``episodes`` noisy
            episodes of its arriving episodes (a stochastic environment; nan if none
            arrives); in a deterministic one the re-flown arrival time.
        arrival_time_error: its standard error (0 in a deterministic environment).
        arrival_fraction: the fraction of those episodes that arrive (deterministic: 0 or 1).
    """

    reached: Array
    arrival_time: Array
    steps: Array
    left_domain: Array
    path: Array
    trajectory: Trajectory
    reflown_reached: Array
    reflown_time: Array
    reflown: Trajectory
    relative_time_gap: np.ndarray
    mean_distance: np.ndarray
    max_distance: np.ndarray
    mean_arrival_time: np.ndarray
    arrival_time_error: np.ndarray
    arrival_fraction: np.ndarray


@functools.partial(jax.jit, static_argnames="batch_ndim")
def _greedy(params, cfg: TrainConfig, batch_ndim: int) -> Trajectory:
    actor = cell_batch.networks_for(cfg).actor

    def one(variables):
        return networks.greedy_rollout(actor, variables, cfg.env, rule=cfg.greedy)

    for _ in range(batch_ndim):
        one = jax.vmap(one)
    return one(params)


def greedy_flights(params, config) -> Trajectory:
    """The greedy flight of actor variables (any leading batch axes, e.g. seeds) in their
    config's environment, each cell's heading read by ``config.greedy``."""
    return _greedy(params, as_config(config), batch_ndim=networks.batch_ndim(params))


@functools.partial(jax.jit, static_argnames="batch_ndim")
def _refly(trajectories: Trajectory, env_params, batch_ndim: int) -> Trajectory:
    def one(trajectory):
        return environment.replay(env_params, trajectory.actions, trajectory.length)

    for _ in range(batch_ndim):
        one = jax.vmap(one)
    return one(trajectories)


def refly(trajectories: Trajectory, env_params, refinement: int = 16) -> Trajectory:
    """Flies the actions of (a batch of) trajectories again, ``refinement`` times finer.

    Args:
        trajectories: ``apnjax.env.Trajectory`` with any leading batch axes.
        env_params: the environment they were flown in.
        refinement: the re-flight takes this many times the environment's substeps (>= 1).

    Returns:
        The re-flown trajectories: the same actions, open loop, for the same number of
        steps (a path that arrived but does not arrive again ends truncated).
    """
    _checks.integer_at_least("refinement", refinement, 1)
    fine = environment.finer_substeps(env_params, refinement)
    return _refly(trajectories, fine, batch_ndim=np.ndim(trajectories.length))


@functools.partial(jax.jit, static_argnames=("batch_ndim", "episodes"))
def noisy_greedy_flights(params, cfg: TrainConfig, batch_ndim: int, episodes: int):
    """``episodes`` noisy episodes of the greedy policy of every parameter set: a
    ``Trajectory`` batch of shape (batch..., episodes) (``batch_ndim`` leading axes of
    ``params``, e.g. seeds)."""
    actor = cell_batch.networks_for(cfg).actor
    keys = jax.random.split(jax.random.key(1), episodes)

    def one(variables):
        def episode(key):
            return networks.greedy_rollout(actor, variables, cfg.env, key, rule=cfg.greedy)

        return jax.vmap(episode)(keys)

    for _ in range(batch_ndim):
        one = jax.vmap(one)
    return one(params)


def _monte_carlo(times: np.ndarray) -> tuple[np.ndarray, ...]:
    """(mean arrival time of the arriving, its standard error, arriving fraction)."""
    arrived = np.isfinite(times)
    count = arrived.sum(axis=-1)
    finite = np.where(arrived, times, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, finite.sum(axis=-1) / count, np.nan)
        spread = np.sqrt(np.where(arrived, (times - mean[..., None]) ** 2, 0.0).sum(axis=-1)
                         / np.maximum(count - 1, 1))
        error = np.where(count > 1, spread / np.sqrt(count), np.nan)
    return mean, error, count / times.shape[-1]


def _compare(trajectories: Trajectory, reference) -> tuple[np.ndarray, ...]:
    """``optimality_gap`` of every trajectory of a batch: (gap, mean, max distance) arrays."""
    batch_shape = np.shape(trajectories.length)
    if reference is None:
        nan = np.full(batch_shape, np.nan)
        return nan, nan.copy(), nan.copy()
    count = int(np.prod(batch_shape))
    flat = jax.tree.map(lambda x: np.asarray(x).reshape(count, *x.shape[len(batch_shape):]),
                        trajectories)
    gaps = [optimality_gap(jax.tree.map(lambda x, i=i: x[i], flat), reference)
            for i in range(count)]
    return tuple(np.array([getattr(g, name) for g in gaps]).reshape(batch_shape)
                 for name in ("relative_time_gap", "mean_distance", "max_distance"))


def evaluate(result_or_params, config=None, reference=None, refinement: int = 16,
             episodes: int = 1000, policy: str = "final",
             greedy: str | None = None) -> Evaluation:
    """Rolls out the greedy policy of a training result or of actor parameters.

    Args:
        result_or_params: a ``TrainResult`` (every seed is evaluated) or actor variables,
            optionally with leading batch axes (e.g. seeds).
        config: the ``TrainConfig`` (or ``Preset``) the parameters belong to; defaults to the
            result's; required for bare parameters. Evaluating in another config with the
            same shapes (e.g. another field strength) is allowed.
        reference: optional optimum to compare with, in any form
            ``apnjax.optimal.optimality_gap`` accepts: a result with ``.time`` and ``.path``
            (``apnjax.optimal.exact`` or ``hj``) or a pair ``(time, path)``.
        refinement: the greedy action sequences are flown again with this many times the
            environment's substeps; the gap is measured on the re-flown paths.
        episodes: in a stochastic environment (``translational_diffusion`` or
            ``rotational_diffusion`` given) the greedy policy also flies this many noisy
            episodes per seed: ``mean_arrival_time``, its error and ``arrival_fraction``.
        policy: which policy of a ``TrainResult``: ``"final"`` (its ``params``) or
            ``"best"`` (``best_params``: the curve point whose greedy path arrived soonest;
            deterministic environments only, where that choice is exact).
        greedy: how a heading is read from each cell's policy (``TrainConfig.greedy``:
            ``"mode"`` or ``"mean"``); default: the config's. The policy a run kept was
            chosen by the run's own rule.

    Returns:
        An ``Evaluation`` with the parameters' leading axes.

    Raises:
        ValueError: bare parameters without a config, an unknown ``policy`` or ``greedy``,
            or ``policy="best"`` for bare parameters or a stochastic environment.
    """
    _checks.one_of("policy", policy, POLICIES)
    if greedy is not None:
        _checks.one_of("greedy", greedy, GREEDY_RULES)
    if isinstance(result_or_params, TrainResult):
        cfg = result_or_params.config if config is None else as_config(config)
        if policy == "best" and cfg.env.stochastic:
            raise ValueError(
                "policy='best' was chosen by one noisy greedy flight in a stochastic "
                "environment, which favours a lucky draw: evaluate policy='final' there")
        params = result_or_params.policy_params(policy)
    elif config is None:
        raise ValueError("evaluate needs config= when given bare parameters")
    elif policy != "final":
        raise ValueError("policy='best' needs a TrainResult (bare parameters are one policy)")
    else:
        params, cfg = result_or_params, as_config(config)
    if greedy is not None:
        cfg = dataclasses.replace(cfg, greedy=greedy)
    batch_ndim = networks.batch_ndim(params)
    trajectories = _greedy(params, cfg, batch_ndim=batch_ndim)
    reflown = refly(trajectories, cfg.env, refinement)
    gap, mean_distance, max_distance = _compare(reflown, reference)
    if cfg.env.stochastic:
        _checks.integer_at_least("episodes", episodes, 2)
        flights = noisy_greedy_flights(params, cfg, batch_ndim=batch_ndim, episodes=episodes)
        mean, error, fraction = _monte_carlo(np.asarray(flights.arrival_time))
    else:
        mean = np.asarray(reflown.arrival_time, dtype=float)
        error = np.zeros_like(mean)
        fraction = np.isfinite(mean).astype(float)
    return Evaluation(
        reached=trajectories.arrived, arrival_time=trajectories.arrival_time,
        steps=trajectories.length, left_domain=trajectories.left_domain,
        path=trajectories.positions, trajectory=trajectories,
        reflown_reached=reflown.arrived, reflown_time=reflown.arrival_time, reflown=reflown,
        relative_time_gap=gap, mean_distance=mean_distance, max_distance=max_distance,
        mean_arrival_time=mean, arrival_time_error=error, arrival_fraction=fraction,
    )


class StartsEvaluation(NamedTuple):
    """Greedy flights of trained policies from many start points (see ``from_starts``).

    Attributes:
        starts: (n, 2) the start points.
        targets: (n, 2) the target centre of each flight (the environment's ``target``
            unless others were given).
        reached: (seeds, n) whether each seed's greedy path from each start arrives.
        arrival_time: (seeds, n) its exact arrival time in the environment (inf: not).
        reflown_time: (seeds, n) the same actions flown again ``refinement`` times finer
            (inf where that flight does not arrive): the time to report.
    """

    starts: np.ndarray
    targets: np.ndarray
    reached: np.ndarray
    arrival_time: np.ndarray
    reflown_time: np.ndarray


@jax.jit
def _from_starts(params, starts, targets, cfg: TrainConfig, fine: environment.EnvParams):
    actor = cell_batch.networks_for(cfg).actor

    def one(variables, start, target):
        greedy = networks.greedy_rollout(actor, variables, cfg.env, start=start, target=target,
                                         rule=cfg.greedy)
        again = environment.replay(fine, greedy.actions, greedy.length, start=start,
                                   target=target)
        return greedy.arrived, greedy.arrival_time, again.arrival_time

    over_points = jax.vmap(one, in_axes=(None, 0, 0))
    return jax.vmap(over_points, in_axes=(0, None, None))(params, starts, targets)


def _points(name, values, cfg: TrainConfig) -> np.ndarray:
    points = np.asarray(values, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or not len(points):
        raise ValueError(f"{name} must be an array (n, 2) of points, got shape {points.shape}")
    lower = np.array([cfg.env.domain[0], cfg.env.domain[2]], dtype=np.float64)
    upper = np.array([cfg.env.domain[1], cfg.env.domain[3]], dtype=np.float64)
    for index, point in enumerate(points):
        _checks.point_in_box(f"{name}[{index}]", point, lower, upper)
    return points


def from_starts(result: TrainResult, starts, refinement: int = 16,
                targets=None) -> StartsEvaluation:
    """Flies every seed's greedy policy from each of ``starts`` (e.g. points it never trained
    from: a policy trained with ``EnvParams.start_box`` should navigate from anywhere), and
    each path again ``refinement`` times finer, as ``evaluate`` does from the start.

    Args:
        result: a ``TrainResult`` (leading seed axis).
        starts: (n, 2) start points inside the domain.
        refinement: the re-flight's substeps per environment substep (>= 1).
        targets: (n, 2) a target centre for each start (a policy trained with a
            ``target_box`` senses it), or None (default): the environment's ``target``.

    Returns:
        A ``StartsEvaluation``.

    Raises:
        ValueError: ``starts`` or ``targets`` not of shape (n, 2) (the same n), a point
            outside the domain, a start inside its target's ball, or targets for a policy
            that does not sense the target.
    """
    _checks.integer_at_least("refinement", refinement, 1)
    cfg = result.config
    points = _points("starts", starts, cfg)
    if targets is None:
        goals = np.broadcast_to(np.asarray(cfg.env.target, np.float64), points.shape).copy()
    else:
        if "target" not in cfg.env.observation:
            raise ValueError("targets other than the environment's need a policy that senses "
                             f"the target; this one observes {cfg.env.observation!r}")
        goals = _points("targets", targets, cfg)
        if goals.shape != points.shape:
            raise ValueError(f"targets must pair with starts: shape {goals.shape} for starts "
                             f"{points.shape}")
    inside = np.hypot(*(points - goals).T) <= float(cfg.env.target_radius)
    if inside.any():
        index = int(np.argmax(inside))
        raise ValueError(f"starts[{index}] {tuple(points[index])} lies inside the target ball "
                         f"(radius {float(cfg.env.target_radius):g} around "
                         f"{tuple(goals[index])})")
    fine = environment.finer_substeps(cfg.env, refinement)
    as_float32 = functools.partial(jax.numpy.asarray, dtype="float32")
    reached, times, reflown = _from_starts(result.params, as_float32(points), as_float32(goals),
                                           cfg, fine)
    return StartsEvaluation(points, goals, np.asarray(reached),
                            np.asarray(times, dtype=np.float64),
                            np.asarray(reflown, dtype=np.float64))


class TrainingSummary(NamedTuple):
    """The headline figures of a training run (see ``summarize``).

    Attributes:
        seeds: number of seeds.
        reached: seeds whose final greedy path (``policy="best"``: whose best one so far)
            reaches the target.
        median_time: median final (best) greedy arrival time over all seeds (inf if half
            miss).
        reference_time: the optimum it is compared with (nan if none was given).
        median_gap: (median_time - reference_time) / reference_time (nan without one).
        goal_update: first curve point at which at least ``fraction`` of the seeds reach the
            target and the median greedy time is within ``tolerance`` of the reference
            (without a reference: only the fraction); None if never.
        goal_episodes: mean episodes per seed by then (None if never).
        goal_seconds: wall-clock seconds by then, compilation included (None if never).
        updates: updates done.
        episodes: mean episodes per seed.
        seconds: wall-clock seconds of the run, compilation included.
        steps_per_second: live agent-steps per second, all seeds together, measured after
            the first curve point (so without compilation); nan with a single point.
        live_fraction: live / simulated environment steps over the run.
        fraction, tolerance: the goal's settings.
    """

    seeds: int
    reached: int
    median_time: float
    reference_time: float
    median_gap: float
    goal_update: int | None
    goal_episodes: float | None
    goal_seconds: float | None
    updates: int
    episodes: float
    seconds: float
    steps_per_second: float
    live_fraction: float
    fraction: float
    tolerance: float


def summarize(result: TrainResult, reference_time: float | None = None, fraction: float = 0.9,
              tolerance: float = 0.02, policy: str = "final") -> TrainingSummary:
    """The headline figures of a run: how many seeds arrive, how fast, and when.

    Args:
        result: a ``TrainResult``.
        reference_time: the optimal travel time T* (e.g. ``apnjax.optimal.exact(...).time``).
        fraction: share of seeds that must reach the target for the goal.
        tolerance: largest relative gap of the median greedy time for the goal.
        policy: ``"final"``: each curve point's greedy times as they were; ``"best"``: each
            seed's best greedy time up to the point (what ``TrainResult.best_params`` holds
            at that point), so the goal is when the kept policies meet it.

    Returns:
        A ``TrainingSummary``.

    Raises:
        ValueError: an unknown ``policy``.
    """
    _checks.one_of("policy", policy, POLICIES)
    curves = jax.tree.map(np.asarray, result.curves)
    times = curves.greedy_time  # (seeds, points)
    if policy == "best":
        times = np.minimum.accumulate(times, axis=-1)
    seeds = times.shape[0]
    reference = np.nan if reference_time is None else float(reference_time)
    median = np.median(times, axis=0)
    goal = np.mean(np.isfinite(times), axis=0) >= fraction
    if reference_time is not None:
        goal &= median <= reference * (1.0 + tolerance)
    hit = int(np.argmax(goal)) if goal.any() else None
    seconds = np.asarray(result.wall_seconds)
    steps = curves.agent_steps.sum(axis=0).astype(np.float64)
    rate = ((steps[-1] - steps[0]) / (seconds[-1] - seconds[0]) if len(seconds) > 1
            else np.nan)
    live = np.asarray(result.state.agent_steps, np.float64).sum()
    simulated = np.asarray(result.state.simulated_steps, np.float64).sum()
    return TrainingSummary(
        seeds=seeds, reached=int(np.isfinite(times[:, -1]).sum()),
        median_time=float(median[-1]), reference_time=reference,
        median_gap=float((median[-1] - reference) / reference),
        goal_update=None if hit is None else int(curves.update[0, hit]),
        goal_episodes=None if hit is None else float(curves.episodes[:, hit].mean()),
        goal_seconds=None if hit is None else float(seconds[hit]),
        updates=int(curves.update[0, -1]), episodes=float(curves.episodes[:, -1].mean()),
        seconds=float(seconds[-1]), steps_per_second=float(rate),
        live_fraction=float(live / simulated), fraction=fraction, tolerance=tolerance,
    )


def _median_line(summary: TrainingSummary) -> str:
    return f"{summary.median_time:.4f}" + ("" if np.isnan(summary.reference_time) else (
        f" (optimum {summary.reference_time:.4f}, gap {100 * summary.median_gap:+.2f}%)"))


def format_kept(summary: TrainingSummary) -> str:
    """One line for a ``summarize(..., policy="best")``: the policies the run kept."""
    return (f"best greedy policies kept (result.best_params): {summary.reached}/"
            f"{summary.seeds} arrive, median {_median_line(summary)}")


def format_summary(summary: TrainingSummary) -> str:
    """A few lines of text for a ``TrainingSummary``."""
    lines = [
        f"greedy paths reaching the target: {summary.reached}/{summary.seeds}",
        f"median greedy arrival time: {_median_line(summary)}",
    ]
    goal = f"goal (>= {100 * summary.fraction:.0f}% of the seeds arrive"
    goal += ")" if np.isnan(summary.reference_time) else (
        f", median within {100 * summary.tolerance:g}% of the optimum)")
    if summary.goal_update is None:
        lines.append(f"{goal}: not reached in this run")
    else:
        lines.append(
            f"{goal}: reached at update {summary.goal_update}, {summary.goal_episodes:.0f} "
            f"episodes per seed, {summary.goal_seconds:.0f} s"
        )
    lines.append(
        f"{summary.updates} updates, {summary.episodes:.0f} episodes per seed, "
        f"{summary.seconds:.0f} s; {summary.steps_per_second:,.0f} live agent-steps/s; "
        f"live fraction {summary.live_fraction:.2f}"
    )
    return "\n".join(lines)
