"""The paper's figures, made from saved training results and optimal references.

Every figure function takes a *runs directory* (``apnjax.storage.save_result`` writes one
result per preset into it), draws from the results in it, computes the optimal references it
needs on the fly (``apnjax.optimal.reference.optimal_reference``) unless they are handed in,
and returns the matplotlib Figure:

* ``fig3a`` ... ``fig3d``: linear-I, linear-II, shear-I, shear-II: the greedy heading map of
  the best seed (background), its greedy path and the exact optimum (dashed); the same panel
  of any result, without a runs directory: ``policy_figure(result, name)``;
* ``fig3e`` (grf2-I, grf2-II), ``fig3f`` (grf4-I, grf4-II): the best seed's path over the
  potential U, with the Hamilton-Jacobi optimum (dashed);
* ``figD1``: Dijkstra and A* on linear flows with k = 0.35 and 0.5 against the exact optimum,
  and the greedy paths of tabular Q-learning seeds in the SI's shear flow k = -0.8;
* ``figE1``: degenerate trajectories of linear-II and shear-II: every reaching seed's greedy
  path, their average, two paths of identical step count, the critic's value map.

The *best seed* is ``apnjax.analysis.best_seed``'s.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from apnjax import fields, plot
from apnjax.analysis import best_seed, critic_values, degenerate_pair, greedy_paths, policy_headings
from apnjax.baselines import planners, qlearning
from apnjax.env import EnvParams
from apnjax.optimal.reference import (
    Reference,
    has_closed_form,
    optimal_reference,
)
from apnjax.presets import preset
from apnjax.storage import atomic_write, load_result

# SI Fig. D.1: the planners' linear flows, and the Q-learning shear flow.
PLANNER_STRENGTHS = (0.35, 0.5)
QLEARNING_STRENGTH = -0.8

_OPTIMAL_STYLE = dict(linestyle="--", color="black", linewidth=1.4)


def write_figure(figure: Figure, stem, formats: Sequence[str] = ("png", "pdf"),
                 dpi: int = 150) -> list[Path]:
    """Writes ``figure`` as ``stem.png``, ``stem.pdf`` (atomically) and returns the paths."""
    stem = Path(stem)
    return [
        atomic_write(stem.with_suffix(f".{extension}"),
                     lambda name, extension=extension: figure.savefig(name, format=extension,
                                                                      dpi=dpi))
        for extension in formats
    ]


def _reference_for(name: str, env: EnvParams, references: Mapping | None) -> Reference:
    if references is not None and name in references:
        return references[name]
    return optimal_reference(env)


def _draw_optimal(ax, reference: Reference) -> None:
    if len(reference.path) == 0:
        return
    label = f"optimal ({reference.method}), $T^*$ = {reference.time:.3f}"
    if not reference.certified:
        label = f"uncertified, T = {reference.time:.3f}"
    elif not reference.converged:
        label += " (not converged)"
    ax.plot(reference.path[:, 0], reference.path[:, 1], label=label, **_OPTIMAL_STYLE)


def _learned_label(result, seed: int) -> str:
    time = float(np.asarray(result.arrival_time)[seed])
    reached = int(np.sum(np.asarray(result.reached)))
    count = len(np.asarray(result.reached))
    shown = f"T = {time:.3f}" if math.isfinite(time) else "does not arrive"
    return f"learned, best of {count} ({reached} reach): {shown}"


def _field_label(field) -> str:
    kind = type(field).__name__.removesuffix("Flow").lower()
    return f"{kind} flow, k = {float(field.k):g}" if has_closed_form(field) else kind


def _panel_size(env: EnvParams, width: float = 4.6) -> tuple[float, float]:
    x_min, x_max, y_min, y_max = (float(v) for v in env.domain)
    aspect = (y_max - y_min) / (x_max - x_min)
    return width, min(max(width * aspect * 0.85, 3.2), 7.5)


# ----------------------------------------------------------------------------- Fig. 3


def _policy_figure(runs_dir, name: str, references: Mapping | None) -> Figure:
    result = load_result(runs_dir, name)
    return policy_figure(result, name, _reference_for(name, result.config.env, references))


def policy_figure(result, name: str, reference: Reference | None = None) -> Figure:
    """Fig. 3a-d's panel for any result: the best seed's greedy heading map, its greedy
    path and the optimal path (dashed).

    Args:
        result: a ``TrainResult`` of an environment whose observation is the cell.
        name: the title's name for the case (e.g. the preset's).
        reference: the optimal path to draw (default: ``optimal_reference`` of the
            result's environment).

    Returns:
        The Figure.
    """
    env = result.config.env
    reference = optimal_reference(env) if reference is None else reference
    seed = best_seed(result)
    figure, ax = plt.subplots(figsize=_panel_size(env), constrained_layout=True)
    plot.cell_map(policy_headings(result, seed), env.domain, kind="heading", start=env.start,
                  target=env.target, ax=ax)
    path = greedy_paths(result)[seed]
    ax.plot(path[:, 0], path[:, 1], color=plot.OKABE_ITO[0], linewidth=1.8,
            label=_learned_label(result, seed))
    _draw_optimal(ax, reference)
    x_min, x_max, y_min, y_max = (float(v) for v in env.domain)
    ax.set(xlim=(x_min, x_max), ylim=(y_min, y_max), title=f"{name}: {_field_label(env.field)}")
    ax.legend(loc="best", fontsize=7, framealpha=0.8)
    return figure


def fig3a(runs_dir, *, references: Mapping | None = None) -> Figure:
    """Fig. 3a: linear-I (k = 0.6): policy map, best learned path, exact optimum (dashed).

    Args:
        runs_dir: the runs directory (see the module docstring).
        references: optional ``{preset: Reference}`` to use instead of computing them.

    Returns:
        The Figure.

    Raises:
        ValueError: the preset's result is missing or unreadable.
    """
    return _policy_figure(runs_dir, "linear-I", references)


def fig3b(runs_dir, *, references: Mapping | None = None) -> Figure:
    """Fig. 3b: linear-II (k = 1.0); arguments as ``fig3a``."""
    return _policy_figure(runs_dir, "linear-II", references)


def fig3c(runs_dir, *, references: Mapping | None = None) -> Figure:
    """Fig. 3c: shear-I (k = -0.5); arguments as ``fig3a``."""
    return _policy_figure(runs_dir, "shear-I", references)


def fig3d(runs_dir, *, references: Mapping | None = None) -> Figure:
    """Fig. 3d: shear-II (k = -0.8); arguments as ``fig3a``."""
    return _policy_figure(runs_dir, "shear-II", references)


def _potential_figure(runs_dir, names: Sequence[str], references: Mapping | None) -> Figure:
    results = [load_result(runs_dir, name) for name in names]
    figure, axes = plt.subplots(1, len(names), figsize=(4.8 * len(names), 4.2),
                                constrained_layout=True, squeeze=False)
    for ax, name, result in zip(axes[0], names, results, strict=True):
        env = result.config.env
        reference = _reference_for(name, env, references)
        seed = best_seed(result)
        plot.trajectories(env.field, env.domain, [greedy_paths(result)[seed]], env.start,
                          env.target, target_radius=float(env.target_radius),
                          labels=[_learned_label(result, seed)], background="potential",
                          arrows=False, ax=ax)
        _draw_optimal(ax, reference)
        ax.set_title(name)
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    return figure


def fig3e(runs_dir, *, references: Mapping | None = None) -> Figure:
    """Fig. 3e: grf2-I and grf2-II over the potential U, with the certified optimum (dashed).

    Arguments as ``fig3a``; the reference is computed (``optimal_reference``) unless given.
    """
    return _potential_figure(runs_dir, ("grf2-I", "grf2-II"), references)


def fig3f(runs_dir, *, references: Mapping | None = None) -> Figure:
    """Fig. 3f: grf4-I and grf4-II over the potential U; arguments as ``fig3e``."""
    return _potential_figure(runs_dir, ("grf4-I", "grf4-II"), references)


# ----------------------------------------------------------------------------- SI figures


def _plan_label(name: str, plan_result) -> str:
    return (f"{name}: flown T = {plan_result.followed_time:.3f} "
            f"(planned {plan_result.planned_time:.3f})")


def figD1(runs_dir=None, *, qlearning_steps: int = 4_000_000, qlearning_seeds: int = 5,
          key: int = 0) -> Figure:
    """SI Fig. D.1: classical planners and tabular Q-learning against the exact optimum.

    (a, b) Dijkstra and A* (8 neighbours, the SI's temporal cost) on linear-I's cells for
    k = 0.35 and 0.5, their lattice paths and the exact optimum (dashed); the legend gives the
    time each path takes when flown in the true field. (c) The greedy paths of
    ``qlearning_seeds`` tabular Q-learning runs in the SI's shear flow k = -0.8
    (``apnjax.baselines.qlearning.si_shear_env``), one colour per seed, and the exact optimum.

    Args:
        runs_dir: unused (no saved results are needed); accepted like the other figures'.
        qlearning_steps: environment steps of Q-learning per seed (SI: 4e6).
        qlearning_seeds: independent Q-learning runs.
        key: integer seed of the Q-learning runs.

    Returns:
        The Figure.
    """
    del runs_dir
    figure, axes = plt.subplots(1, 3, figsize=(13.5, 4.4), constrained_layout=True,
                                gridspec_kw=dict(width_ratios=(1.0, 1.0, 0.75)))
    base = preset("linear-I").env
    for ax, k, letter in zip(axes[:2], PLANNER_STRENGTHS, "ab", strict=True):
        env = dataclasses.replace(base, field=fields.linear(k))
        dijkstra, astar = (planners.plan_env(env, method=method) for method in ("dijkstra",
                                                                                 "astar"))
        plot.trajectories(env.field, env.domain, [dijkstra.path], env.start, env.target,
                          target_radius=float(env.target_radius),
                          labels=[_plan_label("Dijkstra", dijkstra)], ax=ax)
        # Dotted on top: the SI finds A*'s path identical to Dijkstra's.
        ax.plot(astar.path[:, 0], astar.path[:, 1], linestyle=":", color=plot.OKABE_ITO[5],
                linewidth=2.2, label=_plan_label("A*", astar))
        _draw_optimal(ax, optimal_reference(env))
        ax.set_title(f"({letter}) linear flow, k = {k}")
        ax.legend(loc="upper left", fontsize=7, framealpha=0.8)

    env = qlearning.si_shear_env(QLEARNING_STRENGTH)
    runs = qlearning.train(env, jax.random.split(jax.random.key(key), qlearning_seeds),
                           qlearning_steps)
    lengths = np.asarray(runs.greedy.length)
    positions = np.asarray(runs.greedy.positions)
    paths = [positions[i, : int(lengths[i]) + 1] for i in range(qlearning_seeds)]
    plot.trajectories(env.field, env.domain, paths, env.start, env.target,
                      target_radius=float(env.target_radius), arrows=False, ax=axes[2])
    _draw_optimal(axes[2], optimal_reference(env))
    arrived = int(np.sum(np.asarray(runs.greedy.arrived)))
    axes[2].set_title(f"(c) Q-learning, k = {QLEARNING_STRENGTH}: "
                      f"{arrived}/{qlearning_seeds} arrive")
    axes[2].legend(loc="upper left", fontsize=6, framealpha=0.8)
    return figure


def figE1(runs_dir, *, references: Mapping | None = None) -> Figure:
    """SI Fig. E.1: degenerate trajectories in linear-II and shear-II.

    Each panel shows the critic's value map of one seed (background), the greedy paths of the
    seeds that reach the target (all seeds if none does) in grey, two of identical step count
    in colour (``degenerate_pair``; the value map is the first one's), their average, and the
    exact optimum (dashed).

    Arguments as ``fig3a``.
    """
    names = ("linear-II", "shear-II")
    results = [load_result(runs_dir, name) for name in names]
    figure, axes = plt.subplots(1, 2, figsize=(9.0, 4.6), constrained_layout=True,
                                gridspec_kw=dict(width_ratios=(1.0, 0.6)))
    for ax, name, result in zip(axes, names, results, strict=True):
        env = result.config.env
        reached = np.asarray(result.reached)
        shown = np.flatnonzero(reached) if reached.any() else np.arange(len(reached))
        pair = degenerate_pair(result)
        seed = pair[0] if pair else best_seed(result)
        plot.cell_map(critic_values(result, seed), env.domain, kind="value", ax=ax)
        paths = greedy_paths(result)
        plot.seed_paths([paths[i] for i in shown], env.start, env.target,
                        highlight=tuple(int(np.flatnonzero(shown == i)[0]) for i in pair),
                        ax=ax)
        _draw_optimal(ax, _reference_for(name, env, references))
        x_min, x_max, y_min, y_max = (float(v) for v in env.domain)
        ax.set(xlim=(x_min, x_max), ylim=(y_min, y_max),
               title=f"{name}: {len(shown)} paths" + (", two degenerate" if pair else ""))
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    return figure


FIGURES: dict[str, Callable[..., Figure]] = {
    "fig3a": fig3a, "fig3b": fig3b, "fig3c": fig3c, "fig3d": fig3d, "fig3e": fig3e,
    "fig3f": fig3f, "figD1": figD1, "figE1": figE1,
}
# The presets whose saved results each figure reads.
FIGURE_PRESETS: dict[str, tuple[str, ...]] = {
    "fig3a": ("linear-I",), "fig3b": ("linear-II",), "fig3c": ("shear-I",),
    "fig3d": ("shear-II",), "fig3e": ("grf2-I", "grf2-II"), "fig3f": ("grf4-I", "grf4-II"),
    "figD1": (), "figE1": ("linear-II", "shear-II"),
}


def figure(name: str, runs_dir, **options) -> Figure:
    """The figure called ``name`` (a key of ``FIGURES``) drawn from ``runs_dir``.

    Raises:
        ValueError: unknown figure name, or a missing or unreadable result.
    """
    if name not in FIGURES:
        raise ValueError(f"unknown figure {name!r}; choose one of {', '.join(FIGURES)}")
    return FIGURES[name](runs_dir, **options)
