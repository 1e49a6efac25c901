"""Publication figures: paths over fields, policy and value maps, learning curves.

Every function draws on a new or a given matplotlib ``Axes`` and returns the ``Figure``, so a
notebook can adjust it. Colours are colour-blind safe: the Okabe-Ito palette for lines,
``cividis`` for magnitudes and potentials, the cyclic ``twilight`` map for headings.

Inputs are plain arrays (NumPy or JAX): an (n, 2) path, a per-cell array of shape (nx, ny)
indexed [i_x, i_y] as ``apnjax.env`` orders cells, or curves of shape (seeds, points).
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np

from apnjax import dynamics
from apnjax.fields import Field, GridField
from apnjax.optimal.gap import resample_path

OKABE_ITO = (
    "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7", "#000000",
)


def _axes(ax, figsize=(4.5, 4.0)):
    if ax is None:
        figure, ax = plt.subplots(figsize=figsize, constrained_layout=True)
        return figure, ax
    return ax.figure, ax


def _extent(domain):
    x_min, x_max, y_min, y_max = (float(v) for v in domain)
    return x_min, x_max, y_min, y_max


def _mark_ends(ax, start, target, target_radius=None):
    ax.plot(*np.asarray(start), "o", color="white", markeredgecolor="black", markersize=8,
            zorder=5, label="start")
    ax.plot(*np.asarray(target), "^", color="white", markeredgecolor="black", markersize=9,
            zorder=5, label="target")
    if target_radius is not None:
        ax.add_patch(plt.Circle(np.asarray(target), float(target_radius), fill=False,
                                color="black", linewidth=0.8, zorder=5))


def field_background(field: Field, domain, *, quantity: str = "speed", n: int = 200,
                     time: float = 0.0):
    """Samples |f| or the potential U on an n x n grid over the domain.

    Args:
        field: an apnjax field.
        domain: (x_min, x_max, y_min, y_max).
        quantity: ``"speed"`` for |f| in units of v0, or ``"potential"`` (fields made from a
            potential only).
        n: samples per side.
        time: the time at which an unsteady field is drawn.

    Returns:
        (x, y, values) with values of shape (n, n) indexed [i_y, i_x] for ``imshow``.
    """
    x_min, x_max, y_min, y_max = _extent(domain)
    x, y = np.linspace(x_min, x_max, n), np.linspace(y_min, y_max, n)
    grid = np.stack(np.meshgrid(x, y, indexing="xy"), axis=-1).astype(np.float32)
    if quantity == "speed":
        values = np.linalg.norm(np.asarray(dynamics.drift(field, grid, time)), axis=-1)
    elif quantity == "potential":
        if not isinstance(field, GridField) or field.potential is None:
            raise ValueError("quantity='potential' needs a field made from a potential")
        values = np.asarray(field.potential_at(grid))
    else:
        raise ValueError(f"quantity must be 'speed' or 'potential', got {quantity!r}")
    return x, y, values


def trajectories(
    field: Field,
    domain,
    paths: Sequence[np.ndarray],
    start,
    target,
    *,
    target_radius=None,
    optimal_path: np.ndarray | None = None,
    labels: Sequence[str] | None = None,
    background: str = "speed",
    arrows: bool = True,
    ax=None,
    time: float = 0.0,
):
    """Paths over a colour map of the field (Fig. 3 of the paper).

    Args:
        field: the field the paths were flown in.
        domain: (x_min, x_max, y_min, y_max) to draw.
        paths: (n_i, 2) arrays, one per path.
        start: (x, y) start, drawn as a circle.
        target: (x, y) target, drawn as a triangle.
        target_radius: if given, the target ball is outlined.
        optimal_path: an (n, 2) reference path, drawn dashed.
        labels: legend labels for ``paths``.
        background: ``"speed"`` (|f|) or ``"potential"`` (U).
        arrows: overlay the direction of f.
        ax: an Axes to draw on (default: a new figure).
        time: the time at which an unsteady field is drawn (the paths' own times differ).

    Returns:
        The Figure.
    """
    figure, ax = _axes(ax)
    x, y, values = field_background(field, domain, quantity=background, time=time)
    image = ax.imshow(values, origin="lower", extent=_extent(domain), cmap="cividis",
                      aspect="equal", interpolation="bilinear")
    figure.colorbar(image, ax=ax, shrink=0.85,
                    label="$|f|/v_0$" if background == "speed" else "$U$")
    if arrows:
        step = max(len(x) // 14, 1)
        gx, gy = np.meshgrid(x[::step], y[::step], indexing="xy")
        f = np.asarray(dynamics.drift(field, np.stack([gx, gy], -1).astype(np.float32), time))
        ax.quiver(gx, gy, f[..., 0], f[..., 1], color="white", alpha=0.5, width=0.003)
    for i, path in enumerate(paths):
        path = np.asarray(path)
        label = labels[i] if labels is not None else None
        ax.plot(path[:, 0], path[:, 1], color=OKABE_ITO[i % len(OKABE_ITO)], linewidth=1.6,
                label=label)
    if optimal_path is not None:
        optimal_path = np.asarray(optimal_path)
        ax.plot(optimal_path[:, 0], optimal_path[:, 1], "--", color="black", linewidth=1.4,
                label="optimal")
    _mark_ends(ax, start, target, target_radius)
    ax.set(xlim=_extent(domain)[:2], ylim=_extent(domain)[2:], xlabel="$x$", ylabel="$y$")
    if labels is not None or optimal_path is not None:
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    return figure


def cell_map(
    values: np.ndarray,
    domain,
    *,
    kind: str = "value",
    start=None,
    target=None,
    paths: Sequence[np.ndarray] = (),
    ax=None,
):
    """A per-cell map: the greedy heading of each cell, or the critic's value (SI Fig. E.1).

    Args:
        values: array (nx, ny) indexed [i_x, i_y]; headings in radians for ``kind="heading"``.
        domain: (x_min, x_max, y_min, y_max) that the cells tile.
        kind: ``"heading"`` (cyclic colour map and arrows) or ``"value"``.
        start: optional start to mark.
        target: optional target to mark.
        paths: optional paths to draw on top.
        ax: an Axes to draw on (default: a new figure).

    Returns:
        The Figure.
    """
    if kind not in ("heading", "value"):
        raise ValueError(f"kind must be 'heading' or 'value', got {kind!r}")
    values = np.asarray(values)
    if values.ndim != 2:
        raise ValueError(f"values must have shape (nx, ny), got {values.shape}")
    figure, ax = _axes(ax)
    if kind == "heading":
        image = ax.imshow(np.mod(values, 2 * np.pi).T, origin="lower", extent=_extent(domain),
                          cmap="twilight", vmin=0.0, vmax=2 * np.pi, aspect="equal")
        colorbar = figure.colorbar(image, ax=ax, shrink=0.85, label=r"heading $\psi$")
        colorbar.set_ticks([0, np.pi / 2, np.pi, 3 * np.pi / 2, 2 * np.pi],
                           labels=["0", r"$\pi/2$", r"$\pi$", r"$3\pi/2$", r"$2\pi$"])
        nx, ny = values.shape
        x_min, x_max, y_min, y_max = _extent(domain)
        stride = max(max(nx, ny) // 18, 1)
        cx = x_min + (np.arange(nx) + 0.5) * (x_max - x_min) / nx
        cy = y_min + (np.arange(ny) + 0.5) * (y_max - y_min) / ny
        gx, gy = np.meshgrid(cx[::stride], cy[::stride], indexing="ij")
        psi = values[::stride, ::stride]
        ax.quiver(gx, gy, np.cos(psi), np.sin(psi), color="black", alpha=0.6, width=0.003,
                  pivot="middle")
    else:
        image = ax.imshow(values.T, origin="lower", extent=_extent(domain), cmap="cividis",
                          aspect="equal")
        figure.colorbar(image, ax=ax, shrink=0.85, label="critic value $V$")
    for i, path in enumerate(paths):
        path = np.asarray(path)
        ax.plot(path[:, 0], path[:, 1], color=OKABE_ITO[i % len(OKABE_ITO)], linewidth=1.4)
    if start is not None and target is not None:
        _mark_ends(ax, start, target)
    ax.set(xlabel="$x$", ylabel="$y$")
    return figure


def learning_curves(
    x: np.ndarray,
    curves: np.ndarray,
    *,
    ylabel: str,
    reference: float | None = None,
    reference_label: str = "optimum",
    label: str | None = None,
    ax=None,
):
    """The mean over seeds with a band from the 10th to the 90th percentile.

    Args:
        x: (points,) the abscissa (episodes, updates or seconds).
        curves: (seeds, points) one curve per seed; NaN entries are ignored.
        ylabel: what the curves measure.
        reference: optional horizontal reference line (e.g. T*).
        reference_label: its legend label.
        label: legend label of the mean curve.
        ax: an Axes to draw on (default: a new figure).

    Returns:
        The Figure.
    """
    curves = np.atleast_2d(np.asarray(curves, dtype=float))
    x = np.asarray(x)
    if curves.shape[-1] != x.shape[0]:
        raise ValueError(f"curves must have shape (seeds, {x.shape[0]}), got {curves.shape}")
    figure, ax = _axes(ax, figsize=(5.0, 3.2))
    with np.errstate(all="ignore"):
        mean = np.nanmean(np.where(np.isfinite(curves), curves, np.nan), axis=0)
        low, high = np.nanpercentile(np.where(np.isfinite(curves), curves, np.nan), [10, 90],
                                     axis=0)
    (line,) = ax.plot(x, mean, color=OKABE_ITO[4], linewidth=1.6, label=label)
    ax.fill_between(x, low, high, color=line.get_color(), alpha=0.25, linewidth=0)
    if reference is not None:
        ax.axhline(reference, color="black", linestyle="--", linewidth=1.0,
                   label=reference_label)
    ax.set(ylabel=ylabel)
    if label is not None or reference is not None:
        ax.legend(fontsize=8)
    return figure


def seed_paths(
    paths: Sequence[np.ndarray],
    start,
    target,
    *,
    optimal_path: np.ndarray | None = None,
    highlight: Sequence[int] = (),
    ax=None,
):
    """The greedy paths of many seeds, their average and the optimum (SI Fig. E.1).

    Args:
        paths: (n_i, 2) arrays, one per seed.
        start: (x, y) start.
        target: (x, y) target.
        optimal_path: optional reference path, drawn dashed.
        highlight: indices of paths to draw in colour (e.g. two degenerate trajectories); the
            others are drawn thin and grey.
        ax: an Axes to draw on (default: a new figure).

    Returns:
        The Figure.
    """
    figure, ax = _axes(ax)
    for i, path in enumerate(paths):
        path = np.asarray(path)
        if i in highlight:
            ax.plot(path[:, 0], path[:, 1], color=OKABE_ITO[[2, 6, 1, 5][highlight.index(i) % 4]],
                    linewidth=1.6)
        else:
            ax.plot(path[:, 0], path[:, 1], color="0.6", linewidth=0.7)
    if len(paths):
        average = np.mean([resample_path(p) for p in paths], axis=0)
        ax.plot(average[:, 0], average[:, 1], color=OKABE_ITO[0], linewidth=2.2,
                label=f"average of {len(paths)}")
    if optimal_path is not None:
        optimal_path = np.asarray(optimal_path)
        ax.plot(optimal_path[:, 0], optimal_path[:, 1], "--", color="black", linewidth=1.4,
                label="optimal")
    _mark_ends(ax, start, target)
    ax.set(xlabel="$x$", ylabel="$y$", aspect="equal")
    ax.legend(fontsize=8)
    return figure
