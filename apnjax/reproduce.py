"""Reproduce the paper: train what is missing, compute the optima and the classical baselines,
and write every figure and the table the paper never printed (learned versus optimal time).

``reproduce(out_dir)`` fills ``out_dir`` with::

    runs/<preset>/result.apnjax    training results (apnjax.storage format); present ones are reused
    figures/<name>.png, .pdf    fig3a ... fig3f, figD1, figE1 (see apnjax.figures)
    results.csv, results.md     one row per preset (see ``Row``)

Every file is written to a temporary file beside its destination and moved into place with
``os.replace``, so an interrupted run leaves either the old file or the new one.

The learned time of a seed is the arrival time of its final greedy action sequence flown
again with 16x finer integration (``apnjax.evaluate``'s re-flight: a time counts only if a
truly flown path achieves it); the table gives the median, minimum and maximum over the seeds
whose re-flown path arrives and how many do, and the gap (median - T*) / T*. The optimum is
exact (``apnjax.optimal.exact``) for the linear and shear flows and the certified flown
optimum (``apnjax.optimal.certified``) for the GRF presets, marked "not converged" with the
graph method's sequence over lattice spacings where its methods disagree
(``apnjax.optimal.reference.optimal_reference``).
"""

from __future__ import annotations

import csv
import dataclasses
import io as text_io
import math
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from apnjax import _checks, config, figures, storage
from apnjax.baselines import planners
from apnjax.env import EnvParams
from apnjax.evaluation import refly
from apnjax.optimal.reference import Reference, convergence_text, optimal_reference
from apnjax.presets import PRESETS, preset
from apnjax.storage import atomic_write
from apnjax.training import train

_STRAIGHT_LINE_SAMPLES = 20_000


@dataclasses.dataclass(frozen=True)
class Settings:
    """How much ``reproduce`` computes.

    Attributes:
        recipe: how missing presets are trained: a name of ``apnjax.config.RECIPES``
            (``"paper"``, ``"fast"``).
        seeds: seeds trained per preset.
        n_updates: updates per training run; None: the recipe's own length (paper: Table
            B.1).
        hj_grids: HJ nodes per side; the last is the grid of the certified optimum's HJ method.
        qlearning_steps: environment steps of each Q-learning run of Fig. D.1.
        qlearning_seeds: Q-learning runs of Fig. D.1.
    """

    recipe: str
    seeds: int
    n_updates: int | None
    hj_grids: tuple[int, ...]
    qlearning_steps: int
    qlearning_seeds: int

    def __post_init__(self):
        config.recipe_named(self.recipe)
        _checks.integer_at_least("seeds", self.seeds, 1)
        if self.n_updates is not None:
            _checks.integer_at_least("n_updates", self.n_updates, 1)
        if not self.hj_grids:
            raise ValueError("hj_grids must name at least one grid")
        for grid in self.hj_grids:
            _checks.integer_at_least("hj_grids", grid, 8)
        _checks.integer_at_least("qlearning_steps", self.qlearning_steps, 1)
        _checks.integer_at_least("qlearning_seeds", self.qlearning_seeds, 1)


# The paper's A2C for the paper's training lengths (hours per preset on a CPU; meant for an
# accelerator), HJ on 201^2 and 401^2 nodes, Q-learning as the SI.
FULL = Settings("paper", 20, None, (201,), 4_000_000, 5)
# Minutes on two CPU cores: the fast recipe (PPO), 3 seeds, 400 updates, HJ on 101^2 and 201^2.
QUICK = Settings("fast", 3, 400, (201,), 1_000_000, 5)


class Row(NamedTuple):
    """One preset's line of the results table (times in units of the preset's, v0 = 1).

    Attributes:
        preset: the preset's name.
        seeds: seeds trained.
        reached: seeds whose final greedy path, re-flown 16x finer, arrives.
        learned_median: median arrival time over those seeds (nan if none arrives).
        learned_min: the fastest of them.
        learned_max: the slowest of them.
        optimum: the reference T* (see ``apnjax.optimal.reference.Reference``).
        gap: (learned_median - optimum) / optimum.
        reference: ``"exact"`` or ``"certified"``.
        certified: exact, or a certified flight that arrives.
        certificate_time: certified: the flown time (inf: no flight arrived); exact: nan.
        straight_line: the time along the straight segment to the target ball with the
            heading that keeps the particle on it (inf where no heading can).
        dijkstra: the time of Dijkstra's path on the preset's cells, flown in the true field.
        astar: the same for A*.
        dijkstra_planned: Dijkstra's own (lattice) estimate of its time.
        astar_planned: A*'s.
        reward: ``"whole steps"`` (the paper's: every step costs R_t in full) or ``"time
            used"`` (the arriving step costs the fraction of it used).
        note: how the optimum was obtained (certified: every method's claimed and flown
            time, the graph's convergence).
        converged: exact, or two methods of the certified optimum agree within 0.5%.
        convergence: the graph method's flown times over lattice spacings ("" for exact).
    """

    preset: str
    seeds: int
    reached: int
    learned_median: float
    learned_min: float
    learned_max: float
    optimum: float
    gap: float
    reference: str
    certified: bool
    certificate_time: float
    straight_line: float
    dijkstra: float
    astar: float
    dijkstra_planned: float
    astar_planned: float
    reward: str
    note: str
    converged: bool = True
    convergence: str = ""


class Reproduction(NamedTuple):
    """What ``reproduce`` wrote.

    Attributes:
        rows: the results table.
        results_csv: path of results.csv.
        results_md: path of results.md.
        figures: paths of the figure files (PNG and PDF).
        runs_dir: the directory of the training results.
        trained: the presets trained in this call (the others were loaded).
        seconds: wall-clock seconds of the call.
    """

    rows: list[Row]
    results_csv: Path
    results_md: Path
    figures: list[Path]
    runs_dir: Path
    trained: list[str]
    seconds: float


def straight_line_time(env: EnvParams, samples: int = _STRAIGHT_LINE_SAMPLES) -> float:
    """The time to the target ball along the straight segment from the start.

    At each point the particle takes the heading that makes its velocity v0 n + f point
    along the segment, moving at s = f.e + sqrt(v0^2 - |f|^2 + (f.e)^2)
    (``apnjax.baselines.planners.speed_along``); the time is the integral of ds / s over the
    segment up to the ball (midpoint rule on ``samples`` points).

    Returns:
        The time, or inf where some point of the segment admits no such heading.
    """
    start = np.asarray(env.start, dtype=np.float64)
    offset = np.asarray(env.target, dtype=np.float64) - start
    distance = float(np.linalg.norm(offset))
    length = distance - float(env.target_radius)
    if length <= 0:
        return 0.0
    direction = offset / distance
    along = (np.arange(samples) + 0.5) * (length / samples)
    points = jnp.asarray(start + along[:, None] * direction, dtype=jnp.float32)
    speed, feasible = planners.speed_along(env.field(points), jnp.asarray(direction, jnp.float32),
                                           float(env.v0))
    if not bool(np.all(feasible)):
        return math.inf
    return float(np.sum((length / samples) / np.asarray(speed, dtype=np.float64)))


def learned_times(result) -> tuple[int, float, float, float]:
    """(seeds that arrive, median, min, max of their arrival times); nan without arrivals.

    The times are those of the final greedy action sequences (``result.greedy``) flown again
    16x more finely (``apnjax.evaluation.refly``), so that only truly flown arrivals count.
    """
    times = np.asarray(refly(result.greedy, result.config.env).arrival_time, dtype=np.float64)
    arrived = times[np.isfinite(times)]
    if arrived.size == 0:
        return 0, math.nan, math.nan, math.nan
    return int(arrived.size), float(np.median(arrived)), float(arrived.min()), float(arrived.max())


def table_row(name: str, result, reference: Reference) -> Row:
    """The results-table line of one preset from its training result and its optimum."""
    env = result.config.env
    reached, median, fastest, slowest = learned_times(result)
    plans = {method: planners.plan_env(env, method=method) for method in planners.METHODS}
    optimum = reference.time
    gap = (median - optimum) / optimum if math.isfinite(optimum) and optimum > 0 else math.nan
    return Row(
        preset=name, seeds=len(np.asarray(result.reached)), reached=reached,
        learned_median=median, learned_min=fastest, learned_max=slowest, optimum=optimum,
        gap=gap, reference=reference.method, certified=reference.certified,
        certificate_time=reference.flown_time, straight_line=straight_line_time(env),
        dijkstra=plans["dijkstra"].followed_time, astar=plans["astar"].followed_time,
        dijkstra_planned=plans["dijkstra"].planned_time,
        astar_planned=plans["astar"].planned_time,
        reward="time used" if env.charge_partial_step else "whole steps", note=reference.note,
        converged=reference.converged, convergence=convergence_text(reference),
    )


# ----------------------------------------------------------------------------- writing


def _number(value) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def results_csv(rows: Sequence[Row]) -> str:
    """The table as CSV text: a header of ``Row``'s fields, then one line per preset."""
    buffer = text_io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(Row._fields)
    for row in rows:
        writer.writerow([_number(value) for value in row])
    return buffer.getvalue()


def _time(value: float, unreachable: str = "does not arrive") -> str:
    if math.isnan(value):
        return "-"
    return f"{value:.3f}" if math.isfinite(value) else unreachable


def _optimum_mark(row: Row) -> str:
    if not row.certified:
        return " (uncertified)"
    if row.reference == "exact":
        return ""
    if row.converged:
        return " (certified)"
    return f" (certified; not converged: graph {row.convergence})"


def results_markdown(rows: Sequence[Row], settings: Settings | None = None) -> str:
    """The table as Markdown, with the notes on each optimum.

    Args:
        rows: the table.
        settings: if given, the training and reference settings are stated above the table.
    """
    lines = ["# Learned versus optimal travel times", ""]
    if settings is not None:
        length = ("the paper's training lengths" if settings.n_updates is None
                  else f"{settings.n_updates} updates")
        lines += [f"Trained with the {settings.recipe} recipe, {settings.seeds} seeds, {length}; "
                  "GRF optima certified by flight (lattice graph, path transcription, HJ on "
                  f"{settings.hj_grids[-1]}^2 nodes).", ""]
    lines += [
        "| environment | seeds reaching | learned T: median [min, max] | optimum T* | gap | "
        "straight line | Dijkstra | A* |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        learned = "-" if row.reached == 0 else (
            f"{row.learned_median:.3f} [{row.learned_min:.3f}, {row.learned_max:.3f}]")
        optimum = _time(row.optimum) + _optimum_mark(row)
        gap = "-" if math.isnan(row.gap) else f"{100 * row.gap:+.1f}%"
        planned = [f"{_time(flown)} ({_time(plan, 'none')})" for flown, plan in
                   ((row.dijkstra, row.dijkstra_planned), (row.astar, row.astar_planned))]
        lines.append(
            f"| {row.preset} | {row.reached}/{row.seeds} | {learned} | {optimum} | {gap} | "
            f"{_time(row.straight_line, 'infeasible')} | {planned[0]} | {planned[1]} |"
        )
    lines += [
        "",
        "Learned: arrival time of each seed's final greedy action sequence, flown again with "
        "16x finer integration. "
        "Gap: (median - T*) / T*. Straight line: along the segment to the target ball with the "
        "heading that keeps the particle on it. Dijkstra / A*: 8 neighbours on the preset's "
        "cells with the SI's temporal cost, the time flown in the true field (the planner's "
        "own estimate in brackets).",
        "",
    ]
    if any(row.reward == "whole steps" for row in rows):
        lines += [
            "With the paper's reward every step costs the same, so the best a learner can be "
            "sure of is ceil(T*/dt) steps: learned times up to one step above T* are optimal "
            "for the discretisation.",
            "",
        ]
    lines += ["## Optima", ""] + [f"- {row.preset}: {row.note}" for row in rows]
    return "\n".join(lines) + "\n"


def _write_text(path: Path, text: str) -> Path:
    def write(name: str) -> None:
        with open(name, "w", encoding="utf-8") as file:
            file.write(text)

    return atomic_write(path, write)


def _writable_directory(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
        handle, probe = tempfile.mkstemp(prefix=".apnjax-probe-", dir=path)
        os.close(handle)
        os.unlink(probe)
    except OSError as error:
        raise ValueError(f"cannot write to the output directory {path}: {error}") from error
    return path


# ----------------------------------------------------------------------------- the run


def training_config(name: str, settings: Settings) -> config.TrainConfig:
    """The ``TrainConfig`` ``reproduce`` trains preset ``name`` with."""
    cfg = config.recipe(settings.recipe, preset(name))
    if settings.n_updates is None:
        return cfg
    return dataclasses.replace(cfg, n_updates=settings.n_updates,
                               curve_every=math.gcd(settings.n_updates, cfg.curve_every))


def _say(progress: bool, message: str) -> None:
    if progress:
        print(f"[apnjax reproduce] {message}", file=sys.stderr, flush=True)


def reproduce(
    out_dir,
    quick: bool = False,
    seeds: int | None = None,
    progress: bool = True,
    *,
    presets: Sequence[str] = PRESETS,
    settings: Settings | None = None,
    figure_names: Sequence[str] | None = None,
) -> Reproduction:
    """Trains what is missing, then writes every figure and the results table.

    Args:
        out_dir: the output directory (created if needed); results already in
            ``out_dir/runs`` are reused, not retrained.
        quick: the small version (``QUICK``: the fast recipe, 3 seeds, 400 updates, coarser HJ
            grids, minutes on two CPU cores) instead of ``FULL`` (the paper's A2C, 20 seeds,
            the paper's training lengths).
        seeds: seeds per preset, overriding the settings'.
        progress: report each stage on stderr and show training progress bars.
        presets: the presets to include (default: all eight); figures that need a preset
            not included are skipped.
        settings: explicit ``Settings`` (overrides ``quick``).
        figure_names: the figures to draw (keys of ``apnjax.figures.FIGURES``); default:
            every figure whose presets are included.

    Returns:
        A ``Reproduction``.

    Raises:
        ValueError: an unknown preset or figure, a figure whose presets are not included,
            an output directory that cannot be written, or a result in ``out_dir/runs`` that
            is not a readable training result (the message names its path).
    """
    began = time.perf_counter()
    for name in presets:
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    drawable = [name for name, needed in figures.FIGURE_PRESETS.items()
                if set(needed) <= set(presets)]
    if figure_names is None:
        figure_names = drawable
    for name in figure_names:
        if name not in figures.FIGURES:
            raise ValueError(f"unknown figure {name!r}; choose from {', '.join(figures.FIGURES)}")
        if name not in drawable:
            raise ValueError(f"figure {name} needs the presets "
                             f"{', '.join(figures.FIGURE_PRESETS[name])}; include them in presets")
    settings = settings or (QUICK if quick else FULL)
    if seeds is not None:
        settings = dataclasses.replace(settings, seeds=seeds)
    out = _writable_directory(Path(out_dir))
    runs_dir = out / "runs"

    results, trained = {}, []
    for name in presets:
        if storage.result_path(runs_dir, name).exists():
            results[name] = storage.load_result(runs_dir, name)
            _say(progress, f"{name}: using the saved result")
            continue
        cfg = training_config(name, settings)
        _say(progress, f"{name}: training {settings.seeds} seeds, {settings.recipe} recipe "
                       f"({cfg.algorithm.name}), "
                       f"{cfg.n_updates} updates")
        results[name] = train(cfg, seeds=settings.seeds, key=0, progress=progress)
        storage.save_result(results[name], runs_dir, name)
        trained.append(name)

    references, rows = {}, []
    for name in presets:
        _say(progress, f"{name}: optimum and baselines")
        references[name] = optimal_reference(results[name].config.env,
                                                     hj_grids=settings.hj_grids)
        rows.append(table_row(name, results[name], references[name]))
    csv_path = _write_text(out / "results.csv", results_csv(rows))
    md_path = _write_text(out / "results.md", results_markdown(rows, settings))

    written = []
    for name in figure_names:
        draw = figures.FIGURES[name]
        _say(progress, f"drawing {name}")
        if name == "figD1":
            figure = draw(runs_dir, qlearning_steps=settings.qlearning_steps,
                          qlearning_seeds=settings.qlearning_seeds)
        else:
            figure = draw(runs_dir, references=references)
        written += figures.write_figure(figure, out / "figures" / name)
        plt.close(figure)
    seconds = time.perf_counter() - began
    _say(progress, f"done in {seconds:.0f} s: {md_path}")
    return Reproduction(rows, csv_path, md_path, written, runs_dir, trained, seconds)
