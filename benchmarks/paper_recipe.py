"""The paper recipe on one preset at Table B.1's length (or a multiple), checkpointed (issue 11).

Trains ``config.paper(preset(NAME))`` for 20 seeds with a checkpoint about every tenth of the
run, printing every curve point; run again with the same ``--dir`` to continue a run that was
stopped (``--time-limit``) or killed, or with a larger ``--length`` to train a finished run
further at the same constant rates. At the end it flies every seed's final and kept ("best")
greedy policy again at 16x the substeps and prints the arrivals and the gaps to the exact
ball optimum, and the live agent-steps per second over the whole run.

    python benchmarks/paper_recipe.py linear-I --dir runs/paper-linear-I
    python benchmarks/paper_recipe.py linear-I --dir runs/paper-linear-I --length 2
    python benchmarks/paper_recipe.py linear-I --report runs/paper-linear-I.apnjax --figures docs

A paper-length linear-I run at 20 seeds takes more than an hour on a 2-core CPU
(BENCHMARKS.md, "The paper recipe at 20 seeds").
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import matplotlib
import numpy as np

import apnjax
from apnjax import config, storage
from apnjax.agents.policy_head import GREEDY_RULES
from apnjax.optimal.reference import optimal_reference

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from apnjax import figures, plot  # noqa: E402


def _log(started: float):
    def log(point) -> None:
        times = np.asarray(point.greedy_time)
        reached = np.asarray(point.greedy_reached)
        print(f"{time.perf_counter() - started:8.0f} s  update "
              f"{int(np.asarray(point.update).ravel()[0]):7d}  greedy {reached.sum()}/"
              f"{reached.size}  median {np.median(times):.4f}  best {times.min():.4f}  "
              f"sampled success {np.nanmean(point.success_rate):.3f}  mean episode "
              f"{np.nanmean(point.mean_length):.1f}", flush=True)
    return log


def run(name: str, folder, seeds: int = 20, key: int = 0, length: float | None = None,
        time_limit: float | None = None, checkpoint_every: int | None = None,
        cfg: config.TrainConfig | None = None):
    """Trains (or continues, from ``folder``'s newest checkpoint) the paper recipe.

    Args:
        name: the preset.
        folder: the checkpoint folder; the finished result is also saved beside it as
            ``FOLDER.apnjax``.
        seeds, key: as ``apnjax.train``'s.
        length: the run's length as a multiple of Table B.1's (rounded to whole curve
            points); a finished run is continued to a larger one. None: Table B.1's for a
            new run, the planned length for one the folder holds.
        time_limit: stop after the first curve point this many seconds in (continue later).
        checkpoint_every: updates between checkpoints (default: about a tenth of the run;
            one is also written when the run stops).
        cfg: the configuration instead of ``config.paper(preset(name))`` (tests).

    Returns:
        The ``TrainResult`` so far.

    Raises:
        ValueError: a ``length`` shorter than the run the folder holds was planned.
    """
    folder = Path(folder)
    cfg = config.paper(apnjax.preset(name)) if cfg is None else cfg
    n_updates = cfg.curve_every * max(1, round((1.0 if length is None else length)
                                               * cfg.n_updates / cfg.curve_every))
    log = _log(time.perf_counter())
    if storage.checkpoints(folder):
        earlier = storage.load(storage.latest_checkpoint(folder))
        planned = earlier.config.n_updates
        if length is not None and n_updates < planned:
            raise ValueError(f"length {length} is {n_updates} updates, shorter than the "
                             f"{planned} the run in {folder} was planned for; give at least "
                             f"{planned / cfg.n_updates:g} or leave it out")
        if n_updates > planned:
            earlier = earlier._replace(config=config.replace(earlier.config,
                                                             n_updates=n_updates))
        result = apnjax.resume(earlier, progress=False, time_limit=time_limit,
                               checkpoint_dir=folder, checkpoint_every=checkpoint_every,
                               on_curve=log)
    else:
        result = apnjax.train(config.replace(cfg, n_updates=n_updates), seeds=seeds, key=key,
                              progress=False, time_limit=time_limit, checkpoint_dir=folder,
                              checkpoint_every=checkpoint_every, on_curve=log)
    apnjax.save(result, folder.with_suffix(".apnjax"))
    return result


def report(result, greedy: str | None = None) -> dict:
    """Re-flies the final and the kept greedy policies, read by ``greedy`` (default: the run's
    own rule, ``result.config.greedy``); prints and returns the figures."""
    exact = optimal_reference(result.config.env)  # as draw's: the exact optimum on these flows
    curves = result.curves
    updates = np.asarray(curves.update)[0]
    reached = np.asarray(curves.greedy_reached)
    first = [int(updates[np.argmax(row)]) if row.any() else None for row in reached]
    seconds = float(np.asarray(result.wall_seconds)[-1])
    live_steps = float(np.asarray(curves.agent_steps)[:, -1].sum())
    summary = dict(reference=float(exact.time), updates=int(updates[-1]), seconds=seconds,
                   live_steps_per_s=live_steps / seconds, first_greedy_arrival=first)
    greedy = result.config.greedy if greedy is None else greedy
    summary["greedy"] = greedy
    print(f"T* = {float(exact.time):.4f}; {updates[-1]} updates in {seconds:.0f} s, "
          f"{live_steps / seconds:,.0f} live agent-steps/s over the run; first greedy "
          f"arrivals (updates): {first}")
    for policy in ("final", "best"):
        flown = apnjax.evaluate(result, reference=exact, policy=policy, greedy=greedy)
        gaps = 100 * np.asarray(flown.relative_time_gap)
        arrive = np.isfinite(gaps)
        median = float(np.median(gaps))
        summary[policy] = dict(arrive=int(arrive.sum()), median_gap=median,
                               best_gap=float(gaps.min()),
                               within_3=int(np.sum(gaps <= 3)), within_5=int(np.sum(gaps <= 5)),
                               gaps=np.sort(gaps).tolist(), steps=np.sort(flown.steps).tolist())
        print(f"{policy} (by the {greedy}): {arrive.sum()}/{arrive.size} arrive re-flown, "
              f"median gap {median:+.2f}%, best {gaps.min():+.2f}%, within 3%: "
              f"{np.sum(gaps <= 3)}, within 5%: {np.sum(gaps <= 5)}")
        print(f"  gaps (%): {np.round(np.sort(gaps), 2).tolist()}")
        print(f"  steps: {np.sort(flown.steps).tolist()}")
    return summary


def draw(result, name: str, folder) -> list[Path]:
    """Writes the run's Fig. 3-style panel (``paper_fig3_NAME.png``: the best seed's policy
    map and greedy path over the exact optimum) and its learning curves
    (``paper_curves_NAME.png``: the median greedy arrival time with the 10-90% band of the
    arriving seeds, and the fractions of greedy paths and sampled episodes that arrive,
    against episodes per seed) into ``folder``; returns their paths."""
    reference = optimal_reference(result.config.env)  # one solve for both figures
    stem = name.replace("-", "_")
    written = figures.write_figure(figures.policy_figure(result, name, reference),
                                   Path(folder) / f"paper_fig3_{stem}", formats=("png",),
                                   dpi=110)
    curves = result.curves
    episodes = np.asarray(curves.episodes)[0]
    times = np.asarray(curves.greedy_time, dtype=float)
    figure, (time_ax, share_ax) = plt.subplots(2, 1, figsize=(5.6, 4.6), sharex=True,
                                               constrained_layout=True)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        # Points where no seed arrives have no band (all-NaN columns): left empty.
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.median(times, axis=0)  # inf while fewer than half the seeds arrive
        low, high = np.nanpercentile(np.where(np.isfinite(times), times, np.nan), [10, 90],
                                     axis=0)
    t_star = float(reference.time)
    time_ax.plot(episodes, np.where(np.isfinite(median), median, np.nan),
                 color=plot.OKABE_ITO[4], label=f"median of {times.shape[0]} seeds")
    time_ax.fill_between(episodes, low, high, color=plot.OKABE_ITO[4], alpha=0.25,
                         linewidth=0, label="10-90% of arriving seeds")
    time_ax.axhline(t_star, color="black", ls="--", lw=1, label=f"optimum $T^*$ = {t_star:.3f}")
    time_ax.axhline(1.03 * t_star, color="grey", ls=":", lw=1, label="+3%")
    time_ax.set(ylabel="greedy arrival time", ylim=(0.97 * t_star, 1.6 * t_star),
                title=f"{name}: the paper's A2C at its rates, {times.shape[0]} seeds")
    time_ax.legend(fontsize=7)
    share_ax.plot(episodes, np.mean(np.asarray(curves.greedy_reached), axis=0),
                  color=plot.OKABE_ITO[5], label="greedy paths arriving")
    share_ax.plot(episodes, np.nanmean(np.asarray(curves.success_rate), axis=0),
                  color=plot.OKABE_ITO[2], label="sampled episodes arriving")
    share_ax.set(xlabel="episodes per seed", ylabel="fraction")
    share_ax.legend(fontsize=7)
    written += figures.write_figure(figure, Path(folder) / f"paper_curves_{stem}",
                                    formats=("png",), dpi=110)
    plt.close("all")
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("preset", nargs="?", default="linear-I",
                        help="the preset to train (with --report: the name in the figures)")
    parser.add_argument("--dir", help="checkpoint folder (continued if it holds checkpoints)")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--key", type=int, default=0)
    parser.add_argument("--length", type=float, default=None,
                        help="the run's length as a multiple of Table B.1's (default: 1 for "
                             "a new run, the planned length for a continued one)")
    parser.add_argument("--time-limit", type=float, default=None, help="seconds")
    parser.add_argument("--checkpoint-every", type=int, default=None, help="updates")
    parser.add_argument("--report", help="only report on this saved result")
    parser.add_argument("--greedy", choices=GREEDY_RULES, default=None,
                        help="read the greedy policies by this rule (default: the run's own; "
                             "the kept policy was chosen by the run's own)")
    parser.add_argument("--figures", help="also draw the run's panel and curves into this "
                                          "folder")
    args = parser.parse_args()
    if args.report:
        result = apnjax.load(args.report)
    elif not args.dir:
        parser.error("--dir is needed to train")
    else:
        result = run(args.preset, args.dir, args.seeds, args.key, args.length,
                     args.time_limit, args.checkpoint_every)
    report(result, args.greedy)
    if args.figures:
        for path in draw(result, args.preset, args.figures):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
