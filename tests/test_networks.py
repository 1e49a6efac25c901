import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import env, fields
from apnjax.agents import networks
from apnjax.env import EnvParams

N_CELLS = 12


def _dense_on_one_hot(variables, cells, hidden_names, out_name):
    """The paper's network written with nn.Dense on the one-hot cell, same parameters."""
    params = variables["params"]
    x = jax.nn.one_hot(cells, N_CELLS)
    x = nn.relu(nn.Dense(params["lookup"]["kernel"].shape[1]).apply(
        {"params": params["lookup"]}, x))
    for name in hidden_names:
        x = nn.relu(nn.Dense(params[name]["kernel"].shape[1]).apply({"params": params[name]}, x))
    return nn.Dense(params[out_name]["kernel"].shape[1]).apply({"params": params[out_name]}, x)


def _assert_trees_close(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


def _randomised(variables, key):
    """Parameters with non-zero biases, so that every term of the gradient is exercised."""
    leaves, tree = jax.tree.flatten(variables)
    keys = jax.random.split(key, len(leaves))
    return jax.tree.unflatten(tree, [jax.random.normal(k, x.shape) * 0.3
                                     for k, x in zip(keys, leaves, strict=True)])


def test_cell_dense_equals_dense_on_one_hot_in_outputs_and_gradients():
    layer = networks.CellDense(N_CELLS, 5)
    variables = _randomised(layer.init(jax.random.key(0), jnp.int32(0)), jax.random.key(1))
    cells = jnp.array([0, 3, 3, 11, 7])
    dense = nn.Dense(5)
    one_hot = jax.nn.one_hot(cells, N_CELLS)
    np.testing.assert_allclose(layer.apply(variables, cells), dense.apply(variables, one_hot),
                               rtol=1e-6, atol=1e-6)
    weights = jnp.arange(25.0).reshape(5, 5)

    def loss_lookup(v):
        return jnp.sum(weights * layer.apply(v, cells) ** 2)

    def loss_dense(v):
        return jnp.sum(weights * dense.apply(v, one_hot) ** 2)

    _assert_trees_close(jax.grad(loss_lookup)(variables), jax.grad(loss_dense)(variables))
    # A dense layer initialised by flax gets the same scale: lecun_normal with fan_in = cells.
    fresh = layer.init(jax.random.key(2), jnp.int32(0))["params"]["kernel"]
    assert fresh.shape == (N_CELLS, 5)
    assert float(jnp.std(fresh)) == pytest.approx(1 / np.sqrt(N_CELLS), rel=0.5)


@pytest.mark.parametrize("which", ["actor", "critic"])
def test_networks_equal_the_dense_one_hot_network(which):
    actor = networks.Actor(N_CELLS, n_outputs=6, hidden=(8, 4))
    critic = networks.Critic(N_CELLS, hidden=N_CELLS)
    module = actor if which == "actor" else critic
    variables = _randomised(module.init(jax.random.key(0), jnp.int32(0)), jax.random.key(3))
    cells = jnp.array([1, 5, 5, 0, 11, 2])
    names = (["hidden_1"], "logits") if which == "actor" else ([], "value")

    def reference(v):
        out = _dense_on_one_hot(v, cells, *names)
        return out if which == "actor" else out[..., 0]

    np.testing.assert_allclose(module.apply(variables, cells), reference(variables),
                               rtol=1e-5, atol=1e-6)
    grad_lookup = jax.grad(lambda v: jnp.sum(jnp.sin(module.apply(v, cells))))(variables)
    grad_dense = jax.grad(lambda v: jnp.sum(jnp.sin(reference(v))))(variables)
    _assert_trees_close(grad_lookup, grad_dense)


def test_with_rows_restricts_the_network_to_gathered_rows():
    critic = networks.Critic(N_CELLS, hidden=7)
    variables = _randomised(critic.init(jax.random.key(0), jnp.int32(0)), jax.random.key(4))
    cells = jnp.array([9, 2, 4])
    on_rows, rows = networks.with_rows(critic, variables, cells)
    np.testing.assert_allclose(on_rows.apply(rows, jnp.arange(3)), critic.apply(variables, cells),
                               rtol=1e-6)
    full = jax.grad(lambda v: jnp.sum(critic.apply(v, cells) ** 2))(variables)
    restricted = jax.grad(lambda v: jnp.sum(on_rows.apply(v, jnp.arange(3)) ** 2))(rows)
    np.testing.assert_allclose(networks.table(restricted), networks.table(full)[cells],
                               rtol=1e-6)
    untouched = np.setdiff1d(np.arange(N_CELLS), cells)
    assert not np.any(networks.table(full)[untouched])
    _assert_trees_close(networks.without_table(restricted), networks.without_table(full))


def test_greedy_rollout_follows_the_most_probable_heading():
    params = EnvParams(field=fields.linear(0.0), domain=(0.0, 1.0, 0.0, 1.0), start=(0.05, 0.5),
                       target=(0.9, 0.5), target_radius=0.05, dt=0.1, resolution=(4, 4),
                       n_headings=8, max_steps=20)
    actor = networks.Actor(params.n_cells, params.n_headings, hidden=(4, 4))
    variables = actor.init(jax.random.key(0), jnp.int32(0))
    # Heading 0 (along +x) made the most probable in every cell by the output bias.
    logits = dict(variables["params"]["logits"])
    logits["bias"] = jnp.zeros(8).at[0].set(5.0)
    variables = {"params": {**variables["params"], "logits": logits}}
    trajectory = networks.greedy_rollout(actor, variables, params)
    straight = env.rollout(jax.random.key(0), params, lambda key, obs: jnp.int32(0))
    assert bool(trajectory.arrived)
    np.testing.assert_array_equal(trajectory.actions, straight.actions)
    assert float(trajectory.time) == pytest.approx(0.8, abs=1e-5)  # (0.9 - 0.05 - 0.05) / v0


def test_make_networks_uses_the_environment_sizes():
    params = dataclasses.replace(
        EnvParams(field=fields.linear(0.0), domain=(0.0, 1.0, 0.0, 1.0), start=(0.1, 0.1),
                  target=(0.9, 0.9), target_radius=0.05, dt=0.1), resolution=(3, 5), n_headings=7
    )
    actor, critic = networks.make_networks(params, (10, 6), 15)
    logits = actor.apply(actor.init(jax.random.key(0), jnp.int32(0)), jnp.arange(15))
    assert logits.shape == (15, 7)
    values = critic.apply(critic.init(jax.random.key(0), jnp.int32(0)), jnp.arange(15))
    assert values.shape == (15,)


@pytest.mark.parametrize("which", ["actor", "critic"])
def test_all_rows_in_order_equals_the_lookup_of_every_cell(which):
    # cells=None (the trainer's chunk loss) must be the lookup of 0..n-1 without its gather.
    module = (networks.Actor(N_CELLS, n_outputs=6, hidden=(8, 4)) if which == "actor"
              else networks.Critic(N_CELLS, hidden=7))
    variables = _randomised(module.init(jax.random.key(0), jnp.int32(0)), jax.random.key(5))
    every = jnp.arange(N_CELLS)
    np.testing.assert_array_equal(module.apply(variables, None), module.apply(variables, every))
    _assert_trees_close(jax.grad(lambda v: jnp.sum(jnp.sin(module.apply(v, None))))(variables),
                        jax.grad(lambda v: jnp.sum(jnp.sin(module.apply(v, every))))(variables))
