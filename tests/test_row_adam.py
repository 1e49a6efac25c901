"""agents.row_adam: Adam on the visited rows of a table equals optax's Adam on those rows."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

from apnjax.agents.row_adam import RowAdamState, scale_by_row_adam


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
