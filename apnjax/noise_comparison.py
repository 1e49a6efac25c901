"""Learning under noise judged against the optimum under noise (issue 14, section 3).

For one environment and one noise strength, ``compare_under_noise`` trains the fast recipe on
the noisy environment and flies three policies in it with the same flights and the same count:

* the learned one: every seed's greedy policy (its cell's heading by ``config.greedy``);
* the optimum under noise: ``optimal.stochastic``'s policy for that noise;
* the plan without noise: the deterministic optimum's policy (``stochastic`` at D = 0 on the
  same grid), flown with the noise it ignored.

An episode costs its arrival time, or, when it leaves the domain, the time until then plus
the exit cost (the environment's boundary penalty in time), as ``Flights.cost`` counts it.
``benchmarks/noise_learning.py`` and ``notebooks/noise.ipynb`` print and draw these rows.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import NamedTuple

import matplotlib.pyplot as plt
import numpy as np

from apnjax import _checks, config
from apnjax.env import EnvParams
from apnjax.evaluation import noisy_greedy_flights
from apnjax.optimal import markov_chain
from apnjax.plot import OKABE_ITO
from apnjax.training import train


class NoiseComparison(NamedTuple):
    """The three policies' expected costs at one noise strength.

    Attributes:
        translational_diffusion, rotational_diffusion: the noise (D_t, D_r).
        learned: (seeds,) mean cost of each seed's greedy policy over the flights.
        learned_error: (seeds,) its standard error.
        optimum_chain: the chain's minimum expected cost (``StochasticSolution.time``).
        optimum: the optimum's policy flown: mean cost.
        optimum_error: its standard error.
        plan: the deterministic plan flown with the noise: mean cost.
        plan_error: its standard error.
        train_seconds: wall-clock of the training (compilation included).
    """

    translational_diffusion: float
    rotational_diffusion: float
    learned: np.ndarray
    learned_error: np.ndarray
    optimum_chain: float
    optimum: float
    optimum_error: float
    plan: float
    plan_error: float
    train_seconds: float


def _mean_and_error(costs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean cost and its standard error over the last axis (the episodes).

    A time-out costs inf: identical costs (one deterministic flight, even an infinite one)
    have no spread, and a mean made infinite by some of the episodes has an infinite error,
    never NaN.
    """
    mean = costs.mean(axis=-1)
    with np.errstate(invalid="ignore"):
        spread = costs.std(axis=-1)
    identical = np.all(costs == costs[..., :1], axis=-1)
    spread = np.where(identical, 0.0, np.where(np.isfinite(mean), spread, np.inf))
    return mean, spread / np.sqrt(costs.shape[-1])


def exit_cost(env: EnvParams) -> float:
    """The cost in time of leaving the domain: the boundary penalty over the step cost."""
    return float(env.boundary_penalty_multiplier * env.max_steps * env.dt)


def compare_under_noise(
    env: EnvParams,
    translational_diffusion: float,
    rotational_diffusion: float,
    *,
    seeds: int = 20,
    n_updates: int | None = None,
    grid: int = 241,
    episodes: int = 2000,
    plan: markov_chain.StochasticSolution | None = None,
) -> NoiseComparison:
    """Trains on ``env`` with the given noise and flies the three policies in it.

    Args:
        env: the environment; its diffusion coefficients are replaced (and its substeps
            chosen again automatically).
        translational_diffusion: D_t (>= 0).
        rotational_diffusion: D_r (>= 0).
        seeds: seeds of the fast recipe's training (>= 1).
        n_updates: its updates (>= 1); None: the fast recipe's for the environment with
            this noise (``config.NOISY_UPDATES`` under noise, 800 without).
        grid: nodes per side of the chains (``optimal.stochastic``).
        episodes: flights per policy (>= 2).
        plan: the deterministic optimum on the same grid, if already solved (``stochastic``
            with no diffusion and this function's grid and exit cost); solved if None.

    Returns:
        A ``NoiseComparison``.

    Raises:
        ValueError: a negative or non-finite diffusion, or bad counts.
    """
    _checks.non_negative("translational_diffusion", translational_diffusion)
    _checks.non_negative("rotational_diffusion", rotational_diffusion)
    _checks.integer_at_least("seeds", seeds, 1)
    if n_updates is not None:
        _checks.integer_at_least("n_updates", n_updates, 1)
    _checks.integer_at_least("episodes", episodes, 2)
    # substeps=None re-chooses the automatic substeps, which are at least NOISY_SUBSTEPS
    # when the step is noisy.
    noisy = dataclasses.replace(env, translational_diffusion=translational_diffusion,
                                rotational_diffusion=rotational_diffusion, substeps=None)
    exit_time = exit_cost(env)
    solve = dict(radius=env.target_radius, grid=grid, exit_time=exit_time,
                 decision_interval=env.dt, n_headings=env.n_headings, v0=env.v0)
    if plan is None:
        plan = markov_chain.stochastic(env.field, env.domain, env.start, env.target, **solve)

    started = time.perf_counter()
    recipe = config.fast(noisy)
    n_updates = recipe.n_updates if n_updates is None else n_updates
    # Curves are not used here: keep the recipe's interval when it divides the length.
    curve_every = recipe.curve_every if n_updates % recipe.curve_every == 0 else n_updates
    result = train(config.replace(recipe, n_updates=n_updates, curve_every=curve_every),
                   seeds=seeds, progress=False)
    train_seconds = time.perf_counter() - started
    flights = markov_chain.Flights.of(noisy_greedy_flights(
        result.params, result.config, batch_ndim=1, episodes=episodes))
    learned, learned_error = _mean_and_error(flights.cost(exit_time))

    best = markov_chain.stochastic(env.field, env.domain, env.start, env.target,
                                   translational_diffusion=translational_diffusion,
                                   rotational_diffusion=rotational_diffusion, **solve)
    optimum, optimum_error = _mean_and_error(
        markov_chain.fly(best, noisy, episodes).cost(exit_time))
    naive, naive_error = _mean_and_error(
        markov_chain.fly(plan, noisy, episodes, key=1).cost(exit_time))
    return NoiseComparison(
        translational_diffusion=float(translational_diffusion),
        rotational_diffusion=float(rotational_diffusion),
        learned=learned, learned_error=learned_error, optimum_chain=float(best.time),
        optimum=float(optimum), optimum_error=float(optimum_error), plan=float(naive),
        plan_error=float(naive_error), train_seconds=train_seconds,
    )


def table(rows: Sequence[NoiseComparison]) -> str:
    """The rows as a Markdown table (learned: median of the seeds and the best seed)."""
    lines = [
        "| D_t | D_r | learned, median of seeds | best seed | optimum under noise: chain | "
        "flown | deterministic plan flown | learned / optimum flown | training s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        median = float(np.median(row.learned))
        lines.append(
            f"| {row.translational_diffusion:g} | {row.rotational_diffusion:g} | {median:.4f} | "
            f"{row.learned.min():.4f} | {row.optimum_chain:.4f} | {row.optimum:.4f} +- "
            f"{row.optimum_error:.4f} | {row.plan:.4f} +- {row.plan_error:.4f} | "
            f"{median / row.optimum - 1:+.1%} | {row.train_seconds:.0f} |")
    return "\n".join(lines)


def figure(rows: Sequence[NoiseComparison], *, ax=None):
    """Mean cost against the rotational diffusion: learned, optimum under noise, plan.

    The learned curve is the median of the seeds with a band from the best to the worst
    seed; the other two carry their Monte-Carlo standard errors.

    Args:
        rows: ``compare_under_noise`` results, one per noise strength (one D_t).
        ax: an Axes to draw on (default: a new figure).

    Returns:
        The Figure.
    """
    if not rows:
        raise ValueError("rows must hold at least one NoiseComparison")
    rows = sorted(rows, key=lambda row: row.rotational_diffusion)
    d_r = np.array([row.rotational_diffusion for row in rows])
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.0, 3.4), constrained_layout=True)
    else:
        fig = ax.figure
    learned = np.array([np.median(row.learned) for row in rows])
    ax.plot(d_r, learned, "o-", color=OKABE_ITO[4], label="learned (median of seeds)")
    ax.fill_between(d_r, [row.learned.min() for row in rows],
                    [row.learned.max() for row in rows], color=OKABE_ITO[4], alpha=0.2,
                    linewidth=0)
    for name, colour, label in (("optimum", OKABE_ITO[2], "optimum under noise (flown)"),
                                ("plan", OKABE_ITO[5], "deterministic plan (flown)")):
        ax.errorbar(d_r, [getattr(row, name) for row in rows],
                    yerr=[getattr(row, f"{name}_error") for row in rows], fmt="s--",
                    color=colour, capsize=3, label=label)
    if np.all(d_r > 0) and d_r.size > 1:
        ax.set_xscale("log")
    translational = sorted({row.translational_diffusion for row in rows})
    ax.set(xlabel="rotational diffusion $D_r$", ylabel="mean cost (time)",
           title="D_t = " + ", ".join(f"{value:g}" for value in translational))
    ax.legend(fontsize=8)
    return fig
