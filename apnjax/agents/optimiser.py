"""Adam on the networks through optax: dense, as PyTorch would, or on the visited rows.

Both learning rates decay linearly (``optax.linear_schedule``) to ``final_lr_fraction`` of
their start over the run's Adam steps, and each network's gradient is clipped to the global
norm ``max_grad_norm``. ``row_updates="dense"`` scatters the row gradients of a batch into a
full gradient and runs ``optax.chain(optax.clip_by_global_norm, optax.adam(schedule))`` on
every parameter. The other two run the same Adam on the shared (non-table) weights and a row
Adam (``apnjax.agents.row_adam``) on the visited table rows only, so that an update costs
O(visited cells) instead of O(cells):
- ``"deferred"`` is dense Adam's arithmetic, deferred: a row not visited for k steps receives
  the k momentum steps dense Adam would have given it when it is next read (``current``: the
  rollouts and the batch see the rows dense Adam would hold) or written, and at the end of
  every chunk of updates (``settle``). Equal to ``"dense"`` up to Adam's eps term.
- ``"lazy"`` lets the moments of unvisited rows pause instead of decaying, like PyTorch's
  ``SparseAdam``: it differs from dense once some row is skipped (a visit moves a row once,
  where dense Adam's momentum keeps moving it for tens of steps).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax

from apnjax import env as environment
from apnjax.agents import networks, row_adam
from apnjax.agents.cell_batch import (
    CellBatch,
    Networks,
    batch_chunk,
    both,
    cell_gradients,
    over_chunks,
    row_gradients,
)
from apnjax.agents.position_critic import PositionBatch, value_gradient
from apnjax.agents.row_adam import scale_by_row_adam
from apnjax.agents.sample_batch import SampleBatch, sample_gradients

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.config import TrainConfig

Array = jax.Array


class NetworkState(NamedTuple):
    """One network and its optimiser.

    Attributes:
        params: the flax variables.
        opt_state: the optax state of all parameters (dense rows) or of all but the cell
            table (lazy rows).
        table_moments: the row Adam's state of the cell table (``row_adam.RowAdamState``
            for lazy rows, ``row_adam.DeferredRowAdamState`` for deferred ones); dense: None.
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
    # b1 0.9, b2 0.999 (PyTorch's); eps 1e-8 unless the algorithm says otherwise.
    adam = optax.adam(_schedule(learning_rate, cfg), eps=cfg.algorithm.adam_eps)
    if not clip or cfg.algorithm.max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(cfg.algorithm.max_grad_norm), adam)


def _learning_rates(cfg: TrainConfig) -> tuple[float, float]:
    return cfg.algorithm.actor_lr, cfg.algorithm.critic_lr


def init_network(module, key: Array, cfg: TrainConfig) -> NetworkState:
    """Initial variables of ``module`` and the optimiser state its ``row_updates`` needs."""
    example = (jnp.zeros((2,), jnp.float32) if isinstance(module, networks.PositionCritic)
               else environment.observation_example(cfg.env))
    return network_state(module.init(key, example), cfg)


def _rows(params, cfg: TrainConfig) -> str:
    """How a network's parameters are optimised: ``cfg``'s row updates where it has a cell
    table, dense Adam where it has none (a sense-vector MLP, a ``PositionCritic``)."""
    return cfg.algorithm.row_updates if networks.has_table(params) else "dense"


def network_state(params, cfg: TrainConfig) -> NetworkState:
    """``params`` with a fresh optimiser state (zero moments, step 0) of the layout ``cfg``
    uses for them (``_rows``)."""
    step = jnp.zeros((), jnp.int32)
    # The state's layout does not depend on the learning rate.
    rows = _rows(params, cfg)
    if rows == "dense":
        return NetworkState(params, _optimizer(1.0, cfg, True).init(params), None, step)
    shared = networks.without_table(params)
    table = networks.table(params)
    if rows == "lazy":
        moments = scale_by_row_adam().init(table)
    else:
        moments = row_adam.DeferredRowAdamState(
            jnp.zeros_like(table), jnp.zeros_like(table),
            jnp.full(table.shape[:1], -1, jnp.int32), _future_rates(cfg))
    return NetworkState(params, _optimizer(1.0, cfg, False).init(shared), moments, step)


def _future_rates(cfg: TrainConfig) -> Array:
    # Per unit learning rate: both networks' schedules have the same shape.
    return row_adam.future_rates(_schedule(1.0, cfg), cfg.adam_steps)


def refresh(state: NetworkState, cfg: TrainConfig) -> NetworkState:
    """The state with its deferred rows' rate table made for ``cfg``'s schedule (a run
    resumed with another length or decay); other row updates: ``state`` itself."""
    if _rows(state.params, cfg) != "deferred":
        return state
    return state._replace(table_moments=state.table_moments._replace(future=_future_rates(cfg)))


def current(state: NetworkState, learning_rate, cfg: TrainConfig):
    """The network's variables, to apply it as it stands after the steps taken.

    Deferred rows: the variables carry a ``"deferred"`` collection from which the cell
    table (``networks.CellDense``) and the trainer's row gathers catch every row they read
    up to the present (the table itself holds each row as of its last visit).
    """
    if _rows(state.params, cfg) != "deferred":
        return state.params
    moments = state.table_moments
    deferred = {"mu": moments.mu, "nu": moments.nu, "last": moments.last,
                "future": moments.future, "step": state.step, "rate": learning_rate,
                "eps": cfg.algorithm.adam_eps}
    return {**state.params, "deferred": {"lookup": deferred}}


def current_pair(actor: NetworkState, critic: NetworkState, cfg: TrainConfig) -> tuple:
    """``current`` of the actor and of the critic, at their own learning rates."""
    return both(lambda state, rate: current(state, rate, cfg), (actor, critic),
                _learning_rates(cfg))


def settle(state: NetworkState, learning_rate, cfg: TrainConfig) -> NetworkState:
    """Deferred rows: every row caught up to the present (its ``params`` are then dense
    Adam's, to save, evaluate or prolong). Other row updates: ``state`` itself."""
    if _rows(state.params, cfg) != "deferred":
        return state
    moments = state.table_moments
    kernel, mu, nu = row_adam.caught_up(networks.table(state.params), moments.mu, moments.nu,
                                        moments.last, moments.future, state.step, learning_rate,
                                        cfg.algorithm.adam_eps)
    moments = moments._replace(mu=mu, nu=nu, last=jnp.full_like(moments.last, state.step - 1))
    return state._replace(params=networks.with_table(state.params, kernel),
                          table_moments=moments)


def settle_pair(actor: NetworkState, critic: NetworkState, cfg: TrainConfig) -> tuple:
    """``settle`` of the actor and of the critic."""
    return both(lambda state, rate: settle(state, rate, cfg), (actor, critic),
                _learning_rates(cfg))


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


class HeldRows(NamedTuple):
    """A chunk's table rows as the network holds them now, gathered once for both the
    gradient and the Adam step (the row Adam's moments: deferred rows only)."""

    rows: Array
    mu: Any
    nu: Any


def _held_rows(state: NetworkState, cells: Array, learning_rate,
               cfg: TrainConfig) -> HeldRows:
    """The table rows of ``cells`` (padding: n_cells) as dense Adam holds them after the
    steps taken (deferred rows: caught up, with their moments)."""
    kernel = networks.table(state.params)
    safe = jnp.minimum(cells, kernel.shape[0] - 1)
    if cfg.algorithm.row_updates == "lazy":
        return HeldRows(kernel[safe], None, None)
    moments = state.table_moments
    return HeldRows(*row_adam.caught_up(kernel[safe], moments.mu[safe], moments.nu[safe],
                                        moments.last[safe], moments.future, state.step,
                                        learning_rate, cfg.algorithm.adam_eps))


def _write_rows(state: NetworkState, visited: Array, held: HeldRows, row_grads: Array,
                scale: Array, learning_rate, cfg: TrainConfig) -> NetworkState:
    """The row Adam's step on the table rows of the ``visited`` cells (at the network's step);
    ``held`` are those rows now (``_held_rows``), ``row_grads`` their gradients, before the
    clip's ``scale``."""
    moments, step = state.table_moments, state.step
    rate = _schedule(learning_rate, cfg)(step)
    kernel = networks.table(state.params)
    if cfg.algorithm.row_updates == "lazy":
        updates, moments = scale_by_row_adam(eps=cfg.algorithm.adam_eps).update(
            row_grads * scale, moments, rows=visited, count=step)
        new_rows = held.rows - rate * updates
    else:
        new_rows, mu, nu = row_adam.adam_step(*held, row_grads * scale, step, rate,
                                              cfg.algorithm.adam_eps)
        moments = moments._replace(
            mu=moments.mu.at[visited].set(mu, mode="drop"),
            nu=moments.nu.at[visited].set(nu, mode="drop"),
            last=moments.last.at[visited].set(step, mode="drop"))
    kernel = kernel.at[visited].set(new_rows, mode="drop")
    return state._replace(params=networks.with_table(state.params, kernel),
                          table_moments=moments)


def optimise(nets: Networks, actor: NetworkState, critic: NetworkState, batch, cfg: TrainConfig,
             axes) -> tuple[NetworkState, NetworkState]:
    """One Adam step of both networks on the batch.

    Args:
        nets: the (actor, critic) modules.
        actor, critic: their variables and optimiser states.
        batch: the samples, summed per cell (a ``CellBatch``), one by one (a
            ``SampleBatch``: networks of a sense vector, continuous headings), or summed
            per cell for the actor and one by one for a critic of the position (a
            ``position_critic.PositionBatch``).
        cfg: the configuration (learning rates and their decay, clip, row updates).
        axes: vmap axis names shared by the seeds, or None.

    Returns:
        The updated (actor, critic).
    """
    rates = _learning_rates(cfg)
    if isinstance(batch, SampleBatch):  # networks of a sense vector: no cell table
        grads = sample_gradients(nets, actor.params, critic.params, batch, cfg)
        return both(lambda s, g, lr: _dense_step(s, g, lr, cfg), (actor, critic), grads, rates)
    if isinstance(batch, PositionBatch):
        critic = _dense_step(critic, value_gradient(nets.critic, critic.params, batch.critic),
                             rates[1], cfg)
        (actor,) = _cell_step(nets._replace(critic=None), (actor,), rates[:1], batch.actor,
                              cfg, axes)
        return actor, critic
    return _cell_step(nets, (actor, critic), rates, batch, cfg, axes)


def _cell_step(nets: Networks, states: tuple, rates: tuple, batch: CellBatch,
               cfg: TrainConfig, axes) -> tuple:
    """One Adam step of each network of ``states`` (the actor's, then the cell critic's
    unless ``nets.critic`` is None) on a batch summed per cell."""
    if cfg.algorithm.row_updates == "dense":
        critic_params = states[1].params if len(states) > 1 else None
        grads = cell_gradients(nets, states[0].params, critic_params, batch, cfg, axes)
        return both(lambda s, g, lr: _dense_step(s, g, lr, cfg), states, grads, rates)

    shared_zeros = tuple(jax.tree.map(jnp.zeros_like, networks.without_table(s.params))
                         for s in states)
    no_norm = tuple(jnp.float32(0.0) for _ in states)

    def gradients(states, i):
        """(cells of chunk i, their rows as held now, each network's gradient there)."""
        data = batch_chunk(batch, i, cfg)
        held = both(lambda s, lr: _held_rows(s, data.cells, lr, cfg), states, rates)
        grads = row_gradients(both(lambda s, h: networks.with_table(s.params, h.rows),
                                   states, held), data, nets, cfg)
        return data.cells, held, grads

    def step_rows(states, i, scales):
        # Each row is read once: the rows the gradient is taken at are the ones Adam moves.
        cells, held, grads = gradients(states, i)
        states = both(lambda s, h, g, scale, lr: _write_rows(s, cells, h, networks.table(g),
                                                             scale, lr, cfg),
                      states, held, grads, scales, rates)
        return states, grads

    def add_shared(totals, grads):
        return both(lambda t, g: jax.tree.map(jnp.add, t, networks.without_table(g)), totals,
                    grads)

    if cfg.algorithm.max_grad_norm is None:
        scales = tuple(1.0 for _ in states)

        def body(i, carry):
            states, totals = carry
            states, grads = step_rows(states, i, scales)
            return states, add_shared(totals, grads)

        states, shared = over_chunks(batch.n_unique, cfg, axes, body, (states, shared_zeros))
    else:
        # The clip needs the global norm before any row moves: a first pass sums the norms.
        def measure(i, carry):
            totals, row_norms = carry
            _, _, grads = gradients(states, i)
            row_norms = both(lambda n, g: n + _squared_norm(networks.table(g)), row_norms, grads)
            return add_shared(totals, grads), row_norms

        shared, row_norms = over_chunks(batch.n_unique, cfg, axes, measure,
                                        (shared_zeros, no_norm))
        scales = both(lambda n, s: _global_norm_scale(n + _squared_norm(s), cfg), row_norms,
                      shared)

        def body(i, states):
            return step_rows(states, i, scales)[0]

        states = over_chunks(batch.n_unique, cfg, axes, body, states)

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


# The row arrays of a table's optimiser state: one entry per cell (the row Adam's moments, and
# the step that last wrote each row where the rows are deferred).
_ROW_MOMENTS = ("mu", "nu", "last")


def _split_rows(state: NetworkState) -> tuple[dict, NetworkState]:
    """(the arrays with a row per cell: the table and its row moments; the state without
    them, None in their place)."""
    moments = state.table_moments
    fields = [name for name in _ROW_MOMENTS if name in moments._fields]
    rows = {"table": networks.table(state.params), **{name: getattr(moments, name)
                                                       for name in fields}}
    rest = state._replace(params=networks.without_table(state.params),
                          table_moments=moments._replace(**dict.fromkeys(fields)))
    return rows, rest


def _join_rows(rows: dict, rest: NetworkState) -> NetworkState:
    """The inverse of ``_split_rows``."""
    moments = {name: value for name, value in rows.items() if name != "table"}
    return rest._replace(params=networks.with_table(rest.params, rows["table"]),
                         table_moments=rest.table_moments._replace(**moments))


def epochs(nets: Networks, actor: NetworkState, critic: NetworkState, batch, cfg: TrainConfig,
           axes) -> tuple[NetworkState, NetworkState]:
    """An update's ``cfg.algorithm.epochs`` steps of ``optimise`` on one batch (the same
    arguments)."""
    for _ in range(cfg.algorithm.epochs):
        actor, critic = optimise(nets, actor, critic, batch, cfg, axes)
    return actor, critic


def optimise_seed_after_seed(nets: Networks, actors: NetworkState, critics: NetworkState,
                             batches: CellBatch, cfg: TrainConfig) -> tuple:
    """An update's ``cfg.algorithm.epochs`` steps of ``optimise`` on many seeds (a leading
    axis on every argument but ``nets`` and ``cfg``), one seed after another, each over the
    chunks of its own distinct cells.

    Under ``vmap`` every seed runs as many chunks as the seed with the most distinct cells
    (``cell_batch.loop_count``), and seeds differ by several times in the cells they visit.
    Here the seeds' tables and row moments are viewed as one table of seeds x cells rows
    (a reshape, no copy), each seed's cells offset to its own rows, so that every seed's
    step reads and writes its rows in place and runs only its own chunks.

    A seed runs all its epochs before the next seed begins: its batch's rows (a few MB a
    seed once a policy has learnt) are then still in the cache for its later epochs, where
    epoch after epoch over all seeds would stream every seed's rows from memory again once
    the seeds' rows together outgrow the last-level cache. The seeds share nothing, so the
    order changes no step, except for rounding where XLA fuses the loop's body differently.

    Needs both networks to have a cell table, optimised by rows (``row_updates`` lazy or
    deferred), and a ``CellBatch``.
    """
    n_seeds, n_cells = batches.cells.shape[0], cfg.env.n_cells
    padding = n_seeds * n_cells  # past the last row: dropped by the writes

    def flat(x):
        return x.reshape(n_seeds * n_cells, *x.shape[2:])

    split = both(_split_rows, (actors, critics))
    rows = tuple(jax.tree.map(flat, r) for r, _ in split)
    rests = tuple(rest for _, rest in split)

    def body(seed, carry):
        rows, rests = carry

        def mine(tree):
            return jax.tree.map(lambda x: x[seed], tree)

        batch = mine(batches)
        batch = batch._replace(cells=jnp.where(batch.cells < n_cells,
                                               batch.cells + seed * n_cells, padding))
        states = both(lambda r, rest: _join_rows(r, mine(rest)), rows, rests)
        states = epochs(nets, *states, batch, cfg, None)
        new = both(_split_rows, states)
        rests = both(lambda stacked, one: jax.tree.map(lambda a, b: a.at[seed].set(b),
                                                       stacked, one),
                     rests, tuple(rest for _, rest in new))
        return tuple(r for r, _ in new), rests

    rows, rests = lax.fori_loop(0, n_seeds, body, (rows, rests))

    def per_seed(x):
        return x.reshape(n_seeds, n_cells, *x.shape[1:])

    return both(lambda r, rest: _join_rows(jax.tree.map(per_seed, r), rest), rows, rests)


__all__ = ["NetworkState", "current", "current_pair", "epochs", "init_network", "network_state",
           "optimise", "optimise_seed_after_seed", "refresh", "settle", "settle_pair"]
