"""Input checks shared by the public constructors.

Every check runs on concrete (host) values only: a value that is a JAX tracer, ``None`` or
not numeric is skipped, so constructors that run inside ``jit``/``vmap`` (pytree
unflattening calls ``__post_init__``) never fail or force a device sync there.
"""

from __future__ import annotations

import numbers

import jax
import numpy as np


def concrete(value):
    """Returns ``value`` as a NumPy array, or ``None`` when it is not a concrete number."""
    if value is None or isinstance(value, jax.core.Tracer):
        return None
    if isinstance(value, (tuple, list)):
        parts = [concrete(part) for part in value]
        return None if any(part is None for part in parts) else np.asarray(parts)
    if isinstance(value, (numbers.Number, np.ndarray, np.generic, jax.Array)):
        array = np.asarray(value)
        if np.issubdtype(array.dtype, np.number) or array.dtype == bool:
            return array
    return None


def positive(name: str, value) -> None:
    """Raises ``ValueError`` unless ``value`` is finite and > 0."""
    array = concrete(value)
    if array is not None and not (np.all(np.isfinite(array)) and np.all(array > 0)):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def non_negative(name: str, value) -> None:
    """Raises ``ValueError`` unless ``value`` is finite and >= 0."""
    array = concrete(value)
    if array is not None and not (np.all(np.isfinite(array)) and np.all(array >= 0)):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def target_radius(name: str, value, *, point_allowed: bool = False) -> None:
    """The one contract for a target's radius: a ball of radius > 0 wherever a flight must
    enter it (the environment, ``hj``, ``certified``); ``exact`` and the planners, which can
    end on a point (a closed form, a line crossing), also take 0 (``point_allowed``)."""
    (non_negative if point_allowed else positive)(name, value)


def finite(name: str, value) -> None:
    """Raises ``ValueError`` if ``value`` holds NaN or inf."""
    array = concrete(value)
    if array is not None and not np.all(np.isfinite(array)):
        bad = int(np.size(array) - np.count_nonzero(np.isfinite(array)))
        raise ValueError(f"{name} must be finite; it holds {bad} NaN or inf value(s)")


def integer_at_least(name: str, value, minimum: int) -> None:
    """Raises ``TypeError``/``ValueError`` unless ``value`` is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        raise TypeError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")


def discrete_headings(what: str, params) -> None:
    """``what`` chooses among the environment's headings: refuse continuous ones."""
    if params.n_headings is None:
        raise ValueError(f"{what} chooses among discrete headings: give the environment "
                         "n_headings (an integer >= 2), not None (continuous headings)")


def in_range(name: str, value, low: float, high: float, open_low: bool = False) -> None:
    """Raises ``ValueError`` unless every entry of ``value`` lies in [low, high] (or
    (low, high] with ``open_low``)."""
    array = concrete(value)
    if array is None:
        return
    below = (array <= low) if open_low else (array < low)
    if (below | (array > high)).any() or not (array == array).all():
        bracket = "(" if open_low else "["
        raise ValueError(f"{name} must lie in {bracket}{low:g}, {high:g}], got {value!r}")


def one_of(name: str, value, allowed) -> None:
    """Raises ``ValueError`` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{name} must be one of {sorted(allowed)}, got {value!r}")


def point_in_box(name: str, point, lower, upper) -> None:
    """Raises ``ValueError`` unless the 2-vector ``point`` lies strictly inside the box."""
    p, lo, hi = concrete(point), concrete(lower), concrete(upper)
    if p is None or lo is None or hi is None:
        return
    if p.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {p.shape}")
    finite(name, p)
    if not np.all((p > lo) & (p < hi)):
        raise ValueError(
            f"{name} = ({p[0]:g}, {p[1]:g}) lies outside the domain: allowed is "
            f"{lo[0]:g} < x < {hi[0]:g} and {lo[1]:g} < y < {hi[1]:g}"
        )
