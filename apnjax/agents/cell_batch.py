"""A batch summed per distinct cell, and the gradients of the loss row by row.

A network of the cell index has one table row per cell, so the loss over all samples of a
batch equals a loss over the batch's distinct cells, with per-(cell, action) sums of the
samples' weights as coefficients -- exactly, also for PPO's clipped objective, whose ratio is
the same for every sample of a pair. Gradients are taken chunk by chunk over ``row_chunk``
distinct cells, with each network restricted to the rows of the chunk.

Loops whose length depends on the data take ``axes`` (the vmap axis names shared by the
seeds): the trip count is then the largest over the seeds, so the loop stays unbatched.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from apnjax.agents import networks

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.config import TrainConfig

Array = jax.Array


class CellBatch(NamedTuple):
    """A batch of samples summed per distinct cell; row u describes cell ``cells[u]``.

    Attributes:
        cells: (U,) the distinct cells, padded with n_cells.
        n_unique: how many entries of ``cells`` are real.
        advantage_pos: (U, n_headings) sum over the samples of (cell, action) of
            actor weight x advantage, where the advantage is positive.
        advantage_neg: the same where it is negative.
        old_log_prob: (U, n_headings) log pi_old(a|cell) of the sampled pairs (PPO).
        entropy_weight: (U,) sum of the actor weights of the cell's samples.
        value_weight: (U,) sum of the critic weights w of the cell's samples.
        value_moment: (U,) sum of w x value target.
        baseline_weight: (U, n_headings) sum over the samples of (cell, action) of the actor
            weight, where the advantages still lack the baseline -V(cell) (Monte-Carlo
            returns: A = Q - V is taken where the loss reads the cell's critic row, so the
            critic's table is read once an update); None where they are complete. Then the
            split of ``advantage_pos``/``advantage_neg`` is that of w x Q, not of w x A: only
            their sum is meaningful (no ratio clip).
    """

    cells: Array
    n_unique: Array
    advantage_pos: Array
    advantage_neg: Array
    old_log_prob: Any
    entropy_weight: Array
    value_weight: Array
    value_moment: Array
    baseline_weight: Any = None


class CellIndex(NamedTuple):
    """Where each sample's cell sits among the distinct cells of a batch."""

    cells: Array  # (U,) distinct cells padded with n_cells; U a multiple of the row chunk
    inverse: Array  # position in ``cells`` of every sample, shape of the samples
    n_unique: Array


class Networks(NamedTuple):
    """The actor and critic modules of a configuration."""

    actor: networks.Actor
    critic: networks.Critic


def networks_for(cfg: TrainConfig) -> Networks:
    """The modules that ``cfg`` asks for (paper widths unless it says otherwise)."""
    return Networks(*networks.make_networks(cfg.env, cfg.algorithm.actor_hidden,
                                               cfg.critic_width, cfg.critic_input))


def both(fn, *pairs) -> tuple:
    """``fn`` applied to the actor's and to the critic's entries of ``pairs``."""
    return tuple(fn(*args) for args in zip(*pairs, strict=True))


def loop_count(count: Array, axes) -> Array:
    """A trip count shared by all seeds (so vmap keeps the loop unbatched)."""
    return count if axes is None else lax.pmax(count, axes)


def index_cells(cells: Array, valid: Array, cfg: TrainConfig) -> CellIndex:
    """The distinct cells among the ``valid`` entries of ``cells``, padded to whole chunks."""
    n_cells, chunk = cfg.env.n_cells, cfg.algorithm.row_chunk
    size = chunk * math.ceil(min(cells.size, n_cells + 1) / chunk)
    keyed = jnp.where(valid, cells, n_cells)
    # Cell indices are small integers: mark the visited ones instead of sorting the samples.
    visited = jnp.zeros(n_cells + 1, bool).at[keyed].set(True).at[n_cells].set(False)
    (unique,) = jnp.nonzero(visited, size=size, fill_value=n_cells)
    position = jnp.cumsum(visited) - 1
    inverse = jnp.where(valid, position[keyed], size - 1)
    return CellIndex(unique.astype(jnp.int32), inverse, jnp.sum(visited))


def _chunk_of(array: Array, index: Array, chunk: int) -> Array:
    return lax.dynamic_slice_in_dim(array, index * chunk, chunk)


def over_chunks(n_unique: Array, cfg: TrainConfig, axes, body, initial):
    """``lax.fori_loop`` of ``body(i, carry)`` over the chunks of ``n_unique`` cells."""
    chunk = cfg.algorithm.row_chunk
    chunks = loop_count((n_unique + chunk - 1) // chunk, axes)
    return lax.fori_loop(0, chunks, body, initial)


def _gather(variables, cells: Array, n_cells: int):
    rows, variables = networks.current_rows(variables, jnp.minimum(cells, n_cells - 1))
    return networks.with_table(variables, rows)


def cell_values(critic: networks.Critic, variables, index: CellIndex, cfg: TrainConfig,
            axes) -> Array:
    """V of every distinct cell of ``index``, computed chunk by chunk."""
    chunk = cfg.algorithm.row_chunk
    on_rows = critic.clone(n_cells=chunk)

    def body(i, values):
        cells = _chunk_of(index.cells, i, chunk)
        chunk_values = on_rows.apply(_gather(variables, cells, cfg.env.n_cells), None)
        return lax.dynamic_update_slice_in_dim(values, chunk_values, i * chunk, 0)

    return over_chunks(index.n_unique, cfg, axes, body, jnp.zeros(index.cells.shape))


def aggregate(index: CellIndex, actions: Array, valid: Array, actor_weight: Array,
              advantages: Array, value_weight: Array, targets: Array, old_log_prob,
              n_headings: int, baseline_pending: bool = False) -> CellBatch:
    """Sums the ``valid`` samples' loss coefficients per (cell, action) and per cell.

    Args:
        index: the samples' distinct cells (``index_cells``).
        actions: the sampled actions, shaped like the samples.
        valid: which samples count.
        actor_weight, advantages: each sample's policy-loss weight and advantage.
        value_weight, targets: each sample's value-loss weight and value target.
        old_log_prob: the rollout policy's log-probabilities (PPO), or None.
        n_headings: the number of actions.
        baseline_pending: ``advantages`` are returns Q, whose baseline -V(cell) the loss
            subtracts (``CellBatch.baseline_weight``).

    Returns:
        The ``CellBatch``.
    """
    n_rows = index.cells.size
    inverse = index.inverse.ravel()
    valid = valid.ravel()
    pair = inverse * n_headings + actions.ravel()

    def per_pair(x):
        x = jnp.where(valid, x.ravel(), 0.0)
        return jax.ops.segment_sum(x, pair, n_rows * n_headings).reshape(n_rows, n_headings)

    def per_cell(x):
        return jax.ops.segment_sum(jnp.where(valid, x.ravel(), 0.0), inverse, n_rows)

    weighted = actor_weight * advantages
    old = None
    if old_log_prob is not None:
        # Every sample of a (cell, action) pair carries the same old log-probability.
        slot = jnp.where(valid, pair, n_rows * n_headings)
        old = (jnp.zeros(n_rows * n_headings).at[slot].set(old_log_prob.ravel(), mode="drop")
               .reshape(n_rows, n_headings))
    return CellBatch(
        cells=index.cells, n_unique=index.n_unique,
        advantage_pos=per_pair(jnp.maximum(weighted, 0.0)),
        advantage_neg=per_pair(jnp.minimum(weighted, 0.0)),
        old_log_prob=old, entropy_weight=per_cell(actor_weight),
        value_weight=per_cell(value_weight), value_moment=per_cell(value_weight * targets),
        baseline_weight=per_pair(actor_weight) if baseline_pending else None,
    )


def _chunk_loss(actor_rows, critic_rows, data: CellBatch, nets: Networks,
                cfg: TrainConfig) -> Array:
    """Actor loss + critic loss of one chunk of distinct cells (the networks' variables are
    restricted to the chunk's rows; the two losses share no parameters). Without a cell
    critic (``nets.critic`` None: a critic of the position learns from its own samples) the
    actor loss alone."""
    clip = cfg.algorithm.ratio_clip
    if data.baseline_weight is not None and clip is not None:
        raise ValueError("a batch whose baseline is pending (Monte-Carlo returns) has no "
                         "per-sample advantage signs: it cannot take a ratio clip")
    if data.baseline_weight is not None and nets.critic is None:
        raise ValueError("a batch whose baseline is pending (Monte-Carlo returns) needs the "
                         "cell critic")
    # The restricted networks' tables hold the chunk's rows in order: apply them to all.
    log_probs = jax.nn.log_softmax(nets.actor.apply(actor_rows, None))
    weighted_advantage = data.advantage_pos + data.advantage_neg
    if nets.critic is not None:
        values = nets.critic.apply(critic_rows, None)
    if data.baseline_weight is not None:
        # The critic as it stood before this update: its rows are not yet written.
        weighted_advantage -= lax.stop_gradient(values)[:, None] * data.baseline_weight
    if clip is None:  # the plain policy gradient (both A2Cs)
        surrogate = log_probs * weighted_advantage
    else:
        # Per sample min(r A, clip(r) A) = A min(r, 1 + eps) for A > 0, A max(r, 1 - eps)
        # for A < 0; r is shared by all samples of a (cell, action) pair.
        ratio = jnp.exp(log_probs - data.old_log_prob)
        surrogate = (jnp.minimum(ratio, 1.0 + clip) * data.advantage_pos
                     + jnp.maximum(ratio, 1.0 - clip) * data.advantage_neg)
    entropy = -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)
    entropy_bonus = cfg.algorithm.entropy_coef * jnp.sum(data.entropy_weight * entropy)
    actor_loss = -jnp.sum(surrogate) - entropy_bonus
    if nets.critic is None:
        return actor_loss
    # sum_j w_j (V - Q_j)^2 = W V^2 - 2 V sum_j w_j Q_j + a constant.
    critic_loss = jnp.sum(data.value_weight * values**2 - 2.0 * data.value_moment * values)
    return actor_loss + critic_loss


def batch_chunk(batch: CellBatch, i: Array, cfg: TrainConfig) -> CellBatch:
    """Chunk i of the batch's distinct cells (``row_chunk`` of them; ``n_unique`` dropped)."""
    chunk = cfg.algorithm.row_chunk
    return jax.tree.map(lambda x: _chunk_of(x, i, chunk), batch._replace(n_unique=None))


def _restricted(nets: Networks, cfg: TrainConfig) -> Networks:
    chunk = cfg.algorithm.row_chunk
    return Networks(nets.actor.clone(n_cells=chunk),
                    None if nets.critic is None else nets.critic.clone(n_cells=chunk))


def row_gradients(rows: tuple, data: CellBatch, nets: Networks, cfg: TrainConfig) -> tuple:
    """The gradients of one chunk's loss, one per network of ``nets`` (the actor's, then the
    critic's unless ``nets.critic`` is None), for ``rows``: each network's variables with
    its table holding the chunk's rows (``data`` from ``batch_chunk``)."""
    on_rows = _restricted(nets, cfg)
    if nets.critic is None:
        return (jax.grad(_chunk_loss)(rows[0], None, data, on_rows, cfg),)
    return jax.grad(_chunk_loss, argnums=(0, 1))(*rows, data, on_rows, cfg)


def chunk_gradients(params: tuple, batch: CellBatch, i: Array, nets: Networks,
                    cfg: TrainConfig):
    """(cells of chunk i, the gradient of each network of ``params``); tables restricted to
    the chunk."""
    data = batch_chunk(batch, i, cfg)
    n_cells = cfg.env.n_cells
    rows = tuple(_gather(p, data.cells, n_cells) for p in params)
    return (data.cells, *row_gradients(rows, data, nets, cfg))


def cell_gradients(nets: Networks, actor_params, critic_params, batch: CellBatch,
                   cfg: TrainConfig, axes=None):
    """The full (dense) gradients of the batch loss with respect to both networks.

    Args:
        nets: the (actor, critic) modules; a critic of None: the actor's alone.
        actor_params, critic_params: their variables (``critic_params`` unused without a
            cell critic).
        batch: the samples, summed per cell.
        cfg: the configuration (the algorithm's clip, entropy weight, chunk size).
        axes: vmap axis names shared by the seeds, or None.

    Returns:
        (actor gradient, critic gradient), shaped like the variables; without a cell critic
        (actor gradient,).
    """
    params = (actor_params,) if nets.critic is None else (actor_params, critic_params)

    def body(i, totals):
        cells, *grads = chunk_gradients(params, batch, i, nets, cfg)
        return both(lambda total, grad: _add_rows(total, grad, cells), totals, grads)

    zeros = tuple(jax.tree.map(jnp.zeros_like, p) for p in params)
    return over_chunks(batch.n_unique, cfg, axes, body, zeros)


def _add_rows(total, grad, cells: Array):
    shared = jax.tree.map(jnp.add, networks.without_table(total), networks.without_table(grad))
    rows = networks.table(total).at[cells].add(networks.table(grad), mode="drop")
    return networks.with_table(shared, rows)


__all__ = [
    "CellBatch", "CellIndex", "Networks", "aggregate", "batch_chunk", "both", "cell_gradients",
    "cell_values", "chunk_gradients", "index_cells", "loop_count", "networks_for", "over_chunks",
    "row_gradients",
]
