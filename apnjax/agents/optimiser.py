"""Adam on the networks: dense, as PyTorch would, or lazily on the visited table rows only.

``row_updates="dense"`` scatters the row gradients of a batch into a full gradient and runs
optax's Adam on every parameter. ``"lazy"`` runs the same Adam on the visited rows only and
on the shared (non-table) weights: an update then costs O(visited cells) instead of O(cells),
but the moments of unvisited rows pause instead of decaying (so the two differ once some row
is skipped; they agree while every row is visited).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from apnjax.agents import networks
from apnjax.agents.cell_batch import (
    CellBatch,
    Networks,
    both,
    cell_gradients,
    chunk_gradients,
    over_chunks,
)

if TYPE_CHECKING:  # agents sit above the config layer: they only read its fields
    from apnjax.config import TrainConfig

Array = jax.Array


_ADAM = optax.scale_by_adam()  # b1 0.9, b2 0.999, eps 1e-8: the defaults of optax and PyTorch


class NetworkState(NamedTuple):
    """One network and its optimiser.

    Attributes:
        params: the flax variables.
        adam: optax Adam state of all parameters (dense rows) or of all but the cell table
            (lazy rows).
        table_moments: lazy rows: (mu, nu), the Adam moments of the cell table; else None.
    """

    params: Any
    adam: Any
    table_moments: Any


def _learning_rates(cfg: TrainConfig, count: Array) -> tuple[Array, Array]:
    decay = 1.0 - (1.0 - cfg.final_lr_fraction) * count / cfg.adam_steps
    return cfg.actor_lr * decay, cfg.critic_lr * decay


def _clip_scale(squared_norm: Array, cfg: TrainConfig) -> Array:
    """optax.clip_by_global_norm's factor for a gradient of this squared norm."""
    if cfg.max_grad_norm is None:
        return jnp.float32(1.0)
    norm = jnp.sqrt(squared_norm)
    return jnp.where(norm < cfg.max_grad_norm, 1.0, cfg.max_grad_norm / norm)


def _squared_norm(tree) -> Array:
    return sum(jnp.sum(x * x) for x in jax.tree.leaves(tree))


def _adam_apply(params, grads, adam, learning_rate):
    updates, adam = _ADAM.update(grads, adam)
    return jax.tree.map(lambda p, u: p - learning_rate * u, params, updates), adam


def init_network(module, key: Array, cfg: TrainConfig) -> NetworkState:
    """Initial variables of ``module`` and the Adam state that ``cfg.row_updates`` needs."""
    return network_state(module.init(key, jnp.zeros((), jnp.int32)), cfg)


def network_state(params, cfg: TrainConfig) -> NetworkState:
    """``params`` with a fresh Adam state (zero moments) of the layout ``cfg`` uses."""
    if cfg.row_updates == "dense":
        return NetworkState(params, _ADAM.init(params), None)
    kernel = networks.table(params)
    return NetworkState(params, _ADAM.init(networks.without_table(params)),
                        (jnp.zeros_like(kernel), jnp.zeros_like(kernel)))


def _dense_step(state: NetworkState, grads, learning_rate, cfg: TrainConfig) -> NetworkState:
    scale = _clip_scale(_squared_norm(grads), cfg)
    grads = jax.tree.map(lambda g: g * scale, grads)
    params, adam = _adam_apply(state.params, grads, state.adam, learning_rate)
    return state._replace(params=params, adam=adam)


def _lazy_rows(state: NetworkState, visited: Array, row_grads: Array, scale: Array,
               learning_rate, n_cells: int) -> NetworkState:
    """Adam on the table rows of the ``visited`` cells only (optax's Adam on those rows)."""
    mu, nu = state.table_moments
    rows = jnp.minimum(visited, n_cells - 1)
    row_state = optax.ScaleByAdamState(count=state.adam.count, mu=mu[rows], nu=nu[rows])
    updates, row_state = _ADAM.update(row_grads * scale, row_state)
    kernel = networks.table(state.params)
    kernel = kernel.at[visited].set(kernel[rows] - learning_rate * updates, mode="drop")
    moments = (mu.at[visited].set(row_state.mu, mode="drop"),
               nu.at[visited].set(row_state.nu, mode="drop"))
    return state._replace(params=networks.with_table(state.params, kernel),
                          table_moments=moments)


def optimise(nets: Networks, actor: NetworkState, critic: NetworkState, batch: CellBatch,
             cfg: TrainConfig, axes) -> tuple[NetworkState, NetworkState]:
    """One Adam step of both networks on the batch.

    Args:
        nets: the (actor, critic) modules.
        actor, critic: their variables and optimiser states.
        batch: the samples, summed per cell.
        cfg: the configuration (learning rates and their decay, clip, row updates).
        axes: vmap axis names shared by the seeds, or None.

    Returns:
        The updated (actor, critic).
    """
    rates = _learning_rates(cfg, actor.adam.count)
    if cfg.row_updates == "dense":
        grads = cell_gradients(nets, actor.params, critic.params, batch, cfg, axes)
        return both(lambda s, g, lr: _dense_step(s, g, lr, cfg), (actor, critic), grads, rates)

    n_cells = cfg.env.n_cells
    shared_zeros = tuple(jax.tree.map(jnp.zeros_like, networks.without_table(s.params))
                         for s in (actor, critic))

    def gradients(states, i):
        return chunk_gradients(states[0].params, states[1].params, batch, i, nets, cfg)

    def apply_rows(states, visited, grads, scales):
        return both(lambda s, g, scale, lr: _lazy_rows(s, visited, networks.table(g), scale, lr,
                                                       n_cells), states, grads, scales, rates)

    def add_shared(totals, grads):
        return both(lambda t, g: jax.tree.map(jnp.add, t, networks.without_table(g)), totals,
                    grads)

    if cfg.max_grad_norm is None:
        def body(i, carry):
            states, totals = carry
            visited, *grads = gradients(states, i)
            return apply_rows(states, visited, grads, (1.0, 1.0)), add_shared(totals, grads)

        states, shared = over_chunks(batch.n_unique, cfg, axes, body,
                                     ((actor, critic), shared_zeros))
        scales = (1.0, 1.0)
    else:
        # The clip needs the global norm before any row moves: a first pass sums the norms.
        def measure(i, carry):
            totals, row_norms = carry
            _, *grads = gradients((actor, critic), i)
            row_norms = both(lambda n, g: n + _squared_norm(networks.table(g)), row_norms, grads)
            return add_shared(totals, grads), row_norms

        shared, row_norms = over_chunks(batch.n_unique, cfg, axes, measure,
                                        (shared_zeros, (jnp.float32(0.0), jnp.float32(0.0))))
        scales = both(lambda n, s: _clip_scale(n + _squared_norm(s), cfg), row_norms, shared)

        def body(i, states):
            visited, *grads = gradients(states, i)
            return apply_rows(states, visited, grads, scales)

        states = over_chunks(batch.n_unique, cfg, axes, body, (actor, critic))

    def shared_step(state, grads, scale, lr):
        shared_params = networks.without_table(state.params)
        grads = jax.tree.map(lambda g: g * scale, grads)
        shared_params, adam = _adam_apply(shared_params, grads, state.adam, lr)
        params = networks.with_table(shared_params, networks.table(state.params))
        return state._replace(params=params, adam=adam)

    return both(shared_step, states, shared, scales, rates)


__all__ = ["NetworkState", "init_network", "network_state", "optimise"]
