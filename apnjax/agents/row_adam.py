"""Adam on the visited rows of a table only: paused (lazy) or deferred (dense Adam's arithmetic).

The first layer of both networks is a table with one row per cell, and an update's batch
visits a few of the cells. ``scale_by_row_adam`` keeps Adam's moments for every row but reads
and writes only the rows named in ``rows``: an update costs O(visited rows), not O(rows).
The step count is the network's (shared with the Adam of its other weights) and comes in as
an argument, so that a batch may be applied in chunks of rows, each at the same step.

With every row visited it is ``optax.scale_by_adam`` on the whole table; an unvisited row's
moments pause instead of decaying.

``DeferredRowAdamState`` and its functions are dense Adam computed lazily. Between two visits
of a row, dense Adam keeps moving it on its decaying momentum: after step s with moments
(m, v) and k steps of zero gradient, step s + j moves the row by
rho^j c_(s+j) m / (sqrt(v) + eps_j), with rho = b1 / sqrt(b2) and
c_t = lr_t sqrt(1 - b2^(t+1)) / (1 - b1^(t+1)) the same for every row. The row's part
m / sqrt(v) is fixed while the row is not visited, so the k steps sum to the row's part times
one number, C(s, n) = rho F_(s+1) - rho^(n-s) F_n with F_t = sum_(u >= t) rho^(u-t) c_u: a
table of the schedule, computed once (``future_rates``). Reading a row (``caught_up``) applies
the steps it missed; writing it records the step (``last``). Exact up to eps: the eps term of
every missed step is taken at its first one (it matters only where sqrt(v) is near eps: with
the default 1e-8 a tiny gradient, with a large ``adam_eps`` such as 1e-3 the rows whose
gradients are of that size, and then only while the bias corrections still change, in the
first few thousand steps; a few per cent of a step in a test with eps 1e-3).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax

Array = jax.Array


class RowAdamState(NamedTuple):
    """Adam's first and second moments of every row, shape (rows, width) each."""

    mu: Array
    nu: Array


# Adam's constants (optax's and PyTorch's defaults), shared by every row Adam here.
B1, B2, EPS = 0.9, 0.999, 1e-8
# The future-rate table runs this many steps past the schedule: rho^tail < 1e-9.
_TAIL = math.ceil(math.log(1e-9) / math.log(B1 / math.sqrt(B2)))


class DeferredRowAdamState(NamedTuple):
    """Dense Adam's state of a table, each row as of the step that last wrote it.

    Attributes:
        mu, nu: (rows, width) the moments of every row after step ``last`` of that row.
        last: (rows,) int32, the Adam step that last wrote the row (-1: none yet).
        future: (steps + tail,) the table F of ``future_rates`` for the run's schedule.
    """

    mu: Array
    nu: Array
    last: Array
    future: Array


def future_rates(schedule, steps: int) -> Array:
    """F_t = sum over u >= t of rho^(u - t) c_u for t = 0 .. steps + tail (module docstring).

    ``schedule(t)`` is the learning rate of step t, or its shape (F is linear in it: scale the
    catch-up by the rate); it is constant after ``steps``, and past the table c is taken
    constant, which is exact to 1e-9 relative once the bias corrections are 1.
    """
    rho = B1 / math.sqrt(B2)
    t = jnp.arange(steps + _TAIL + 1)
    count = (t + 1).astype(jnp.float32)
    c = schedule(t) * jnp.sqrt(1.0 - B2**count) / (1.0 - B1**count)
    c = c.at[-1].divide(1.0 - rho)  # the geometric tail beyond the table

    def compose(later, earlier):  # F = b + a F_next, composed from the end
        return earlier[0] * later[0], earlier[1] + earlier[0] * later[1]

    _, future = lax.associative_scan(compose, (jnp.full_like(c, rho), c), reverse=True)
    return future


def caught_up(rows: Array, mu: Array, nu: Array, last: Array, future: Array, step,
              rate=1.0, eps=EPS) -> tuple[Array, Array, Array]:
    """Rows, moments of (k, width) rows last written at steps ``last`` (k,), brought to the
    state dense Adam has after steps 0 .. ``step`` - 1 (the missed steps had zero gradient).

    ``future`` is ``future_rates`` of the schedule divided by ``rate``.
    """
    rho = B1 / math.sqrt(B2)
    end = future.shape[0] - 1
    gap = (step - last).astype(jnp.float32)  # >= 1: the row's own step was the last
    catch = (rho * future[jnp.minimum(last + 1, end)]
             - jnp.exp(gap * math.log(rho)) * future[jnp.minimum(step, end)])
    eps = eps * jnp.sqrt(1.0 - B2 ** (last + 2).astype(jnp.float32)) / math.sqrt(B2)
    rows = rows - (rate * catch)[:, None] * mu / (jnp.sqrt(nu) + eps[:, None])
    missed = gap - 1.0
    return rows, mu * (B1**missed)[:, None], nu * (B2**missed)[:, None]


def adam_step(rows: Array, mu: Array, nu: Array, grads: Array, step,
              learning_rate, eps=EPS) -> tuple[Array, Array, Array]:
    """Adam step ``step`` (0-based) of (k, width) rows: new rows, mu, nu (``optax``'s Adam)."""
    inner = optax.ScaleByAdamState(count=jnp.asarray(step, jnp.int32), mu=mu, nu=nu)
    updates, inner = optax.scale_by_adam(b1=B1, b2=B2, eps=eps).update(grads, inner)
    return rows - learning_rate * updates, inner.mu, inner.nu


def scale_by_row_adam(b1: float = B1, b2: float = B2,
                      eps: float = EPS) -> optax.GradientTransformationExtraArgs:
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


__all__ = ["DeferredRowAdamState", "RowAdamState", "adam_step", "caught_up", "future_rates",
           "scale_by_row_adam"]
