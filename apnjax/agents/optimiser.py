"""Adam on the networks through optax: dense, as PyTorch would, or lazily on the visited rows.

Both learning rates decay linearly (``optax.linear_schedule``) to ``final_lr_fraction`` of
their start over the run's Adam steps, and each network's gradient is clipped to the global
norm ``max_grad_norm``. ``row_updates="dense"`` scatters the row gradients of a batch into a
full gradient and runs ``optax.chain(optax.clip_by_global_norm, optax.adam(schedule))`` on
every parameter. ``"lazy"`` runs the same Adam on the shared (non-table) weights and
``apnjax.agents.row_adam`` on the visited table rows only: an update then costs
O(visited cells) instead of O(cells), but the moments of unvisited rows pause instead of
decaying (so the two differ once some row is skipped; they agree while every row is visited).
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
from apnjax.agents.row_adam import scale_by_row_adam

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.config import TrainConfig

Array = jax.Array


class NetworkState(NamedTuple):
    """One network and its optimiser.

    Attributes:
        params: the flax variables.
        opt_state: the optax state of all parameters (dense rows) or of all but the cell
            table (lazy rows).
        table_moments: lazy rows: the ``row_adam.RowAdamState`` of the cell table; else None.
        step: Adam steps taken (the learning-rate schedule's and the row Adam's count).
    """

    params: Any
    opt_state: Any
    table_moments: Any
    step: Array


def _schedule(learning_rate, cfg: TrainConfig):
    return optax.linear_schedule(learning_rate, learning_rate * cfg.algorithm.final_lr_fraction,
                                 cfg.adam_steps)


def _optimizer(learning_rate, cfg: TrainConfig, clip: bool) -> optax.GradientTransformation:
    """Adam with the run's decaying rate; clipped to ``max_grad_norm`` if ``clip``."""
    adam = optax.adam(_schedule(learning_rate, cfg))  # b1 0.9, b2 0.999, eps 1e-8 (PyTorch's)
    if not clip or cfg.algorithm.max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(cfg.algorithm.max_grad_norm), adam)


def _learning_rates(cfg: TrainConfig) -> tuple[float, float]:
    return cfg.algorithm.actor_lr, cfg.algorithm.critic_lr


def init_network(module, key: Array, cfg: TrainConfig) -> NetworkState:
    """Initial variables of ``module`` and the optimiser state its ``row_updates`` needs."""
    return network_state(module.init(key, jnp.zeros((), jnp.int32)), cfg)


def network_state(params, cfg: TrainConfig) -> NetworkState:
    """``params`` with a fresh optimiser state (zero moments, step 0) of the layout ``cfg`` uses."""
    step = jnp.zeros((), jnp.int32)
    # The state's layout does not depend on the learning rate.
    if cfg.algorithm.row_updates == "dense":
        return NetworkState(params, _optimizer(1.0, cfg, True).init(params), None, step)
    shared = networks.without_table(params)
    return NetworkState(params, _optimizer(1.0, cfg, False).init(shared),
                        scale_by_row_adam().init(networks.table(params)), step)


def _dense_step(state: NetworkState, grads, learning_rate, cfg: TrainConfig) -> NetworkState:
    updates, opt_state = _optimizer(learning_rate, cfg, True).update(grads, state.opt_state,
                                                                     state.params)
    return state._replace(params=optax.apply_updates(state.params, updates),
                          opt_state=opt_state, step=state.step + 1)


def _global_norm_scale(squared_norm: Array, cfg: TrainConfig) -> Array:
    """optax.clip_by_global_norm's factor for a gradient of this squared norm."""
    max_norm = cfg.algorithm.max_grad_norm
    if max_norm is None:
        return jnp.float32(1.0)
    norm = jnp.sqrt(squared_norm)
    return jnp.where(norm < max_norm, 1.0, max_norm / norm)


def _squared_norm(tree) -> Array:
    return sum(jnp.sum(x * x) for x in jax.tree.leaves(tree))


def _lazy_rows(state: NetworkState, visited: Array, row_grads: Array, scale: Array,
               learning_rate, cfg: TrainConfig) -> NetworkState:
    """Row Adam on the table rows of the ``visited`` cells (at the network's step)."""
    updates, moments = scale_by_row_adam().update(row_grads * scale, state.table_moments,
                                                  rows=visited, count=state.step)
    rate = _schedule(learning_rate, cfg)(state.step)
    kernel = networks.table(state.params)
    rows = jnp.minimum(visited, kernel.shape[0] - 1)
    kernel = kernel.at[visited].set(kernel[rows] - rate * updates, mode="drop")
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
    rates = _learning_rates(cfg)
    if cfg.algorithm.row_updates == "dense":
        grads = cell_gradients(nets, actor.params, critic.params, batch, cfg, axes)
        return both(lambda s, g, lr: _dense_step(s, g, lr, cfg), (actor, critic), grads, rates)

    shared_zeros = tuple(jax.tree.map(jnp.zeros_like, networks.without_table(s.params))
                         for s in (actor, critic))

    def gradients(states, i):
        return chunk_gradients(states[0].params, states[1].params, batch, i, nets, cfg)

    def apply_rows(states, visited, grads, scales):
        return both(lambda s, g, scale, lr: _lazy_rows(s, visited, networks.table(g), scale, lr,
                                                       cfg), states, grads, scales, rates)

    def add_shared(totals, grads):
        return both(lambda t, g: jax.tree.map(jnp.add, t, networks.without_table(g)), totals,
                    grads)

    if cfg.algorithm.max_grad_norm is None:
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
        scales = both(lambda n, s: _global_norm_scale(n + _squared_norm(s), cfg), row_norms,
                      shared)

        def body(i, states):
            visited, *grads = gradients(states, i)
            return apply_rows(states, visited, grads, scales)

        states = over_chunks(batch.n_unique, cfg, axes, body, (actor, critic))

    def shared_step(state, grads, scale, lr):
        # The clip's scale is the global norm's over rows and shared weights together.
        shared_params = networks.without_table(state.params)
        grads = jax.tree.map(lambda g: g * scale, grads)
        updates, opt_state = _optimizer(lr, cfg, False).update(grads, state.opt_state,
                                                               shared_params)
        params = networks.with_table(optax.apply_updates(shared_params, updates),
                                     networks.table(state.params))
        return state._replace(params=params, opt_state=opt_state, step=state.step + 1)

    return both(shared_step, states, shared, scales, rates)


__all__ = ["NetworkState", "init_network", "network_state", "optimise"]
