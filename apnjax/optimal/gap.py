"""How far a path is from the optimum: relative travel-time gap and distance to the optimal path."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

_DISTANCE_SAMPLES = 1000


class OptimalityGap(NamedTuple):
    """A path compared with the optimal one.

    Attributes:
        relative_time_gap: (T - T*) / T*; inf if the path did not arrive.
        time: the path's travel time T (inf if it did not arrive).
        reference_time: the optimal time T*.
        mean_distance: the distance from the path to the optimal path, averaged over the
            path's arc length.
        max_distance: the largest distance from a point of the path to the optimal path.
    """

    relative_time_gap: float
    time: float
    reference_time: float
    mean_distance: float
    max_distance: float


def whole_step_floor(optimum: float, dt: float) -> float:
    """The smallest relative gap a learner that counts whole steps of ``dt`` can be sure of:
    ceil(T* / dt) dt / T* - 1 (the paper's reward pays per step, so any path of the optimum's
    step count is as good to it)."""
    return math.ceil(optimum / float(dt) - 1e-9) * float(dt) / optimum - 1.0


def _time_and_path(name: str, value) -> tuple[float, np.ndarray]:
    """Reads (travel time, (n, 2) path) from a result, an env Trajectory or a pair."""
    if hasattr(value, "positions") and hasattr(value, "length"):  # apnjax.env.Trajectory
        if np.ndim(value.length) != 0:
            raise ValueError(
                f"{name} must be one trajectory; got a batch of shape {np.shape(value.length)} "
                "(index one seed, e.g. jax.tree.map(lambda a: a[i], trajectories))"
            )
        path = np.asarray(value.positions, dtype=np.float64)[: int(value.length) + 1]
        time = float(value.time) if bool(value.arrived) else math.inf
    elif hasattr(value, "path") and hasattr(value, "time"):  # ExactSolution, HJSolution
        path = np.asarray(value.path, dtype=np.float64)
        time = float(value.time) if getattr(value, "reachable", True) else math.inf
    elif isinstance(value, tuple) and len(value) == 2:
        time, path = float(value[0]), np.asarray(value[1], dtype=np.float64)
    else:
        raise TypeError(
            f"{name} must be a result with .time and .path, an apnjax.env.Trajectory, or a "
            f"(time, path) pair; got {type(value).__name__}"
        )
    if path.ndim != 2 or path.shape[1] != 2:
        raise ValueError(f"{name}'s path must have shape (n, 2), got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ValueError(f"{name}'s path must be finite")
    if math.isnan(time) or time < 0:
        raise ValueError(f"{name}'s time must be >= 0 (or inf if it did not arrive), got {time}")
    return time, path


def resample_path(path: np.ndarray, count: int = 200) -> np.ndarray:
    """``count`` points evenly spaced in arc length along the polyline, shape (count, 2)
    (its first point repeated if it has no length)."""
    path = np.asarray(path, dtype=float)
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    if arc[-1] == 0:
        return np.repeat(path[:1], count, axis=0)
    s = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=-1)


def _distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """The distance from each point (m, 2) to the nearest point of the polyline (n, 2)."""
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    a, b = polyline[:-1], polyline[1:]
    edge = b - a
    squared_length = np.maximum(np.sum(edge**2, axis=1), 1e-300)
    distances = []
    for chunk in np.array_split(points, max(1, len(points) * len(a) // 2**20)):
        offset = chunk[:, None, :] - a[None]
        along = np.clip(np.sum(offset * edge, axis=-1) / squared_length, 0.0, 1.0)
        nearest = a[None] + along[..., None] * edge[None]
        distances.append(np.min(np.linalg.norm(chunk[:, None, :] - nearest, axis=-1), axis=1))
    return np.concatenate(distances)


def optimality_gap(path_or_result, reference) -> OptimalityGap:
    """Compares a path (learned, planned, ...) with the optimal one for the same target ball.

    Args:
        path_or_result: the path to judge: an ``apnjax.env.Trajectory`` (one episode; its
            time counts only if it arrived), a result with ``.time`` and ``.path`` (e.g. from
            ``apnjax.optimal.exact`` or ``hj``), or a pair ``(time, path)`` with path (n, 2).
        reference: the optimum, in the same forms (e.g. ``exact(field, start, target,
            radius=r)``); it must have a path.

    Returns:
        An ``OptimalityGap``. The distances are one-sided, from the judged path to the
        reference polyline: the mean over evenly spaced arc lengths of the judged path, the
        max over those and its vertices.

    Raises:
        TypeError: an argument is none of the accepted forms.
        ValueError: a misshapen or non-finite path, a negative time, or a reference that did
            not arrive.
    """
    time, path = _time_and_path("path_or_result", path_or_result)
    reference_time, reference_path = _time_and_path("reference", reference)
    if not math.isfinite(reference_time) or len(reference_path) == 0:
        raise ValueError("reference must be a path that reaches the target (finite time)")
    if len(path) == 0:
        raise ValueError("path_or_result has an empty path")
    if reference_time > 0:
        relative = (time - reference_time) / reference_time
    else:
        relative = 0.0 if time == 0 else math.inf
    along = _distance_to_polyline(resample_path(path, _DISTANCE_SAMPLES), reference_path)
    at_vertices = _distance_to_polyline(path, reference_path)
    return OptimalityGap(
        relative_time_gap=float(relative),
        time=time,
        reference_time=reference_time,
        mean_distance=float(np.mean(along)),
        max_distance=float(max(np.max(along), np.max(at_vertices))),
    )
