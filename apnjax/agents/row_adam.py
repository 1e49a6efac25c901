"""Adam on the visited rows of a table only, as an optax ``GradientTransformation``.

The first layer of both networks is a table with one row per cell, and an update's batch
visits a few of the cells. ``scale_by_row_adam`` keeps Adam's moments for every row but reads
and writes only the rows named in ``rows``: an update costs O(visited rows), not O(rows).
The step count is the network's (shared with the Adam of its other weights) and comes in as
an argument, so that a batch may be applied in chunks of rows, each at the same step.

With every row visited it is ``optax.scale_by_adam`` on the whole table; an unvisited row's
moments pause instead of decaying.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

Array = jax.Array


class RowAdamState(NamedTuple):
    """Adam's first and second moments of every row, shape (rows, width) each."""

    mu: Array
    nu: Array


def scale_by_row_adam(b1: float = 0.9, b2: float = 0.999,
                      eps: float = 1e-8) -> optax.GradientTransformationExtraArgs:
    """Adam's scaling of the gradient rows of the visited table rows.

    ``update(row_grads, state, params=None, *, rows, count)``: ``row_grads`` (k, width) are
    the gradients of table rows ``rows`` (k,) (an index >= the table's rows marks padding and
    is ignored), ``count`` is the number of Adam steps already taken (for the bias
    correction). Returns the (k, width) scaled updates and the state with those rows' moments
    advanced.
    """
    adam = optax.scale_by_adam(b1=b1, b2=b2, eps=eps)

    def init_fn(table):
        return RowAdamState(jnp.zeros_like(table), jnp.zeros_like(table))

    def update_fn(row_grads, state, params=None, *, rows, count):
        del params
        safe = jnp.minimum(rows, state.mu.shape[0] - 1)
        inner = optax.ScaleByAdamState(count=count, mu=state.mu[safe], nu=state.nu[safe])
        updates, inner = adam.update(row_grads, inner)
        return updates, RowAdamState(state.mu.at[rows].set(inner.mu, mode="drop"),
                                     state.nu.at[rows].set(inner.nu, mode="drop"))

    return optax.GradientTransformationExtraArgs(init_fn, update_fn)


__all__ = ["RowAdamState", "scale_by_row_adam"]
