"""agents.row_adam: Adam on the visited rows of a table equals optax's Adam on those rows, and
the deferred rows catch up exactly the steps dense Adam takes without them."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from apnjax.agents.row_adam import (
    RowAdamState,
    adam_step,
    caught_up,
    future_rates,
    scale_by_row_adam,
)


def _grads(step, shape=(6, 4)):
    return jax.random.normal(jax.random.key(step), shape)


def test_every_row_visited_equals_optax_adam_on_the_whole_table():
    table = jnp.zeros((6, 4))
    dense, rows = optax.scale_by_adam(), scale_by_row_adam()
    dense_state, row_state = dense.init(table), rows.init(table)
    for step in range(5):
        expected, dense_state = dense.update(_grads(step), dense_state)
        got, row_state = rows.update(_grads(step), row_state, rows=jnp.arange(6),
                                     count=jnp.int32(step))
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(row_state.mu, dense_state.mu, rtol=1e-6)
        np.testing.assert_allclose(row_state.nu, dense_state.nu, rtol=1e-6)


def test_only_the_named_rows_move_and_padding_rows_are_ignored():
    rows = scale_by_row_adam()
    state = RowAdamState(jnp.ones((6, 4)), jnp.ones((6, 4)))
    visited = jnp.array([4, 1, 6])  # 6 = the table's size: padding
    updates, new = rows.update(_grads(0, (3, 4)), state, rows=visited, count=jnp.int32(2))
    moved = np.zeros(6, bool)
    moved[[1, 4]] = True
    changed = np.any(np.asarray(new.mu) != 1.0, axis=1)
    np.testing.assert_array_equal(changed, moved)
    # The visited rows got optax's Adam on exactly their own moments.
    inner = optax.ScaleByAdamState(jnp.int32(2), jnp.ones((2, 4)), jnp.ones((2, 4)))
    expected, _ = optax.scale_by_adam().update(_grads(0, (3, 4))[:2], inner)
    np.testing.assert_allclose(updates[:2], expected, rtol=1e-6)


def test_it_chains_like_any_optax_transformation():
    # Extra arguments pass through optax.chain to the transformations that take them.
    chained = optax.chain(scale_by_row_adam(), optax.scale(-0.1))
    state = chained.init(jnp.zeros((3, 2)))
    updates, _ = chained.update(jnp.ones((3, 2)), state, rows=jnp.arange(3), count=0)
    np.testing.assert_allclose(updates, -0.1, rtol=1e-5)


def _dense_zero_gradient_steps(rows, mu, nu, first, last, schedule, eps=1e-8):
    """NumPy: dense Adam (optax's arithmetic) from step ``first`` to ``last`` with g = 0."""
    rows, mu, nu = (np.asarray(x, np.float64) for x in (rows, mu, nu))
    for step in range(first, last + 1):
        mu, nu = 0.9 * mu, 0.999 * nu
        mu_hat, nu_hat = mu / (1 - 0.9 ** (step + 1)), nu / (1 - 0.999 ** (step + 1))
        rows = rows - float(schedule(step)) * mu_hat / (np.sqrt(nu_hat) + eps)
    return rows, mu, nu


@pytest.mark.parametrize("eps", [1e-8, 1e-4])
@pytest.mark.parametrize(("written", "now"), [(0, 1), (0, 2), (3, 40), (-1, 7), (150, 700)])
def test_caught_up_rows_equal_dense_adam_steps_with_zero_gradient(written, now, eps):
    schedule = optax.linear_schedule(1e-2, 2e-3, 500)
    future = future_rates(schedule, 500)
    rows = _grads(1, (3, 5))
    mu = 0.1 * _grads(2, (3, 5)) * (written >= 0)
    nu = (0.05 * _grads(3, (3, 5))) ** 2 * (written >= 0)
    got = caught_up(rows, mu, nu, jnp.full(3, written), future, jnp.int32(now), eps=eps)
    expected = _dense_zero_gradient_steps(rows, mu, nu, written + 1, now - 1, schedule, eps)
    if eps == 1e-8:
        for g, e in zip(got, expected, strict=True):
            np.testing.assert_allclose(g, e, rtol=2e-5, atol=1e-8)
        return
    # The eps term of every missed step is taken at the first (row_adam's docstring): with an
    # eps near the moments' root the catch-up is exact to a small part of the rows' move.
    moved = np.abs(expected[0] - np.asarray(rows)).max()
    np.testing.assert_allclose(got[0], expected[0], rtol=0, atol=2e-3 * moved)
    for g, e in zip(got[1:], expected[1:], strict=True):
        np.testing.assert_allclose(g, e, rtol=2e-5, atol=1e-8)


def test_future_rates_are_linear_in_the_rate():
    # The trainer keeps one table per unit rate and scales the catch-up by each network's.
    shape = optax.linear_schedule(1.0, 0.1, 60)
    scaled = optax.linear_schedule(3e-3, 3e-4, 60)
    rows, mu, nu = _grads(4, (2, 3)), 0.2 * _grads(5, (2, 3)), 0.01 * _grads(6, (2, 3)) ** 2
    last, now = jnp.array([2, 30]), jnp.int32(45)
    by_shape = caught_up(rows, mu, nu, last, future_rates(shape, 60), now, rate=3e-3)
    by_rate = caught_up(rows, mu, nu, last, future_rates(scaled, 60), now)
    for a, b in zip(by_shape, by_rate, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5)


@pytest.mark.parametrize("eps", [1e-8, 0.05])
def test_adam_step_is_optax_adam(eps):
    rows, grads = _grads(7, (4, 3)), _grads(8, (4, 3))
    mu, nu = 0.1 * _grads(9, (4, 3)), 0.01 * _grads(10, (4, 3)) ** 2
    state = optax.ScaleByAdamState(jnp.int32(5), mu, nu)
    updates, state = optax.scale_by_adam(eps=eps).update(grads, state)
    got_rows, got_mu, got_nu = adam_step(rows, mu, nu, grads, jnp.int32(5), 0.01, eps)
    np.testing.assert_allclose(got_rows, rows - 0.01 * updates, rtol=1e-6)
    np.testing.assert_allclose(got_mu, state.mu, rtol=1e-6)
    np.testing.assert_allclose(got_nu, state.nu, rtol=1e-6)
