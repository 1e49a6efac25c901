"""The A2C trainer: one jitted program that trains many seeds at once.

``make_train(cfg)`` returns a pure function of a PRNG key that runs the whole training of one
seed (PureJaxRL style: a ``lax.scan`` over updates with the rollout inside); ``jax.jit(
jax.vmap(make_train(cfg)))(keys)`` trains many. ``train(cfg, seeds)`` runs the same updates in
jitted chunks of ``cfg.curve_every`` updates, vmapped over seeds, so that a progress bar can
show between chunks; ``sweep`` adds a vmap over swept config values (one compilation for the
whole sweep); ``resume`` continues a saved run.

How an update works (both modes):

1. Roll out the stochastic policy: paper mode runs ``episodes_per_update`` complete episodes
   in ``paper_slots`` slots (a slot that finishes starts the next episode, so few simulated
   steps are dead), fast mode steps ``n_envs`` auto-resetting episodes ``n_steps`` times.
2. Find the distinct cells of the batch and evaluate the critic on them only.
3. Turn the samples into per-sample advantages and value targets (Monte-Carlo returns in
   paper mode, GAE in fast mode) and sum them per (cell, action): a network of the cell
   index has one output per cell, so the loss over all samples equals a loss over the
   distinct cells with these sums as coefficients -- exactly, also for PPO's clipped
   objective, whose ratio is the same for all samples of a (cell, action) pair.
4. Optimise in chunks of ``row_chunk`` distinct cells: gather their table rows, take the
   gradient of the chunk's loss with respect to those rows and the shared weights, then
   either scatter the row gradients into a dense gradient for ordinary Adam
   (``row_updates="dense"``) or apply Adam to those rows only (``"lazy"``).

Under ``train``/``sweep`` the loops whose length depends on the data (episode collection,
chunks of distinct cells) run for the longest seed, with the others idle, so no seed pays for
masking the whole parameter table at every iteration.
"""

from __future__ import annotations

import functools
import math
import numbers
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax

from apnjax import env as environment
from apnjax import sharding
from apnjax.agents import networks
from apnjax.config import SWEEPABLE, TrainConfig, as_config, replace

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


class EnvPool(NamedTuple):
    """Fast mode: the auto-resetting episodes carried from one update to the next."""

    state: environment.EnvState
    obs: Array
    episode_return: Array


class RunnerState(NamedTuple):
    """Everything training carries; with a leading seed axis in a ``TrainResult``.

    Attributes:
        actor, critic: the networks and their optimisers.
        pool: fast mode's running episodes (None in paper mode).
        key: the PRNG key of the next update.
        update: updates done.
        episodes: episodes completed.
        agent_steps: live environment steps taken by the learning policy.
        simulated_steps: environment steps computed (live or idle).
    """

    actor: NetworkState
    critic: NetworkState
    pool: Any
    key: Array
    update: Array
    episodes: Array
    agent_steps: Array
    simulated_steps: Array


class UpdateStats(NamedTuple):
    """What one update saw: sums over the episodes that ended during it."""

    episodes: Array
    return_sum: Array
    length_sum: Array
    arrivals: Array
    live_steps: Array
    simulated_steps: Array


class Curves(NamedTuple):
    """Learning curves, one point every ``curve_every`` updates (last axis).

    Attributes:
        update: updates done at the point.
        episodes: episodes completed so far.
        agent_steps: live environment steps so far.
        mean_return: mean return of the episodes that ended in the interval (nan if none).
        mean_length: their mean length in steps.
        success_rate: the fraction of them that reached the target.
        live_fraction: live / simulated environment steps in the interval.
        greedy_reached: whether the greedy (argmax) policy reaches the target at the point.
        greedy_time: its exact arrival time (inf if it does not arrive).
    """

    update: Array
    episodes: Array
    agent_steps: Array
    mean_return: Array
    mean_length: Array
    success_rate: Array
    live_fraction: Array
    greedy_reached: Array
    greedy_time: Array


class TrainResult(NamedTuple):
    """The outcome of ``train``: arrays carry a leading seed axis.

    Attributes:
        config: the ``TrainConfig``.
        state: the final ``RunnerState`` (resume from it with ``resume``).
        curves: the ``Curves``, shape (seeds, points).
        greedy: the final greedy trajectory of each seed (an ``apnjax.env.Trajectory``).
        wall_seconds: (points,) NumPy array: wall-clock seconds from the start of training
            to each curve point (the first includes compilation; resumed runs continue the
            clock; a sweep's results share one clock).
    """

    config: TrainConfig
    state: RunnerState
    curves: Curves
    greedy: environment.Trajectory
    wall_seconds: np.ndarray

    @property
    def params(self):
        """The actor's variables (the policy), leading seed axis."""
        return self.state.actor.params

    @property
    def reached(self) -> Array:
        """Whether each seed's greedy path reaches the target."""
        return self.greedy.arrived

    @property
    def arrival_time(self) -> Array:
        """Each seed's exact greedy arrival time (inf where it does not arrive)."""
        return jnp.where(self.greedy.arrived, self.greedy.time, jnp.inf)


class CellBatch(NamedTuple):
    """A batch of samples summed per distinct cell; row u describes cell ``cells[u]``.

    Attributes:
        cells: (U,) the distinct cells, padded with n_cells.
        n_unique: how many entries of ``cells`` are real.
        advantage_pos: (U, n_headings) sum over the samples of (cell, action) of
            actor weight x advantage, where the advantage is positive.
        advantage_neg: the same where it is negative.
        old_log_prob: (U, n_headings) log pi_old(a|cell) of the sampled pairs (fast mode).
        entropy_weight: (U,) sum of the actor weights of the cell's samples.
        value_weight: (U,) sum of the critic weights w of the cell's samples.
        value_moment: (U,) sum of w x value target.
    """

    cells: Array
    n_unique: Array
    advantage_pos: Array
    advantage_neg: Array
    old_log_prob: Any
    entropy_weight: Array
    value_weight: Array
    value_moment: Array


class _CellIndex(NamedTuple):
    cells: Array  # (U,) distinct cells padded with n_cells; U a multiple of the row chunk
    inverse: Array  # position in ``cells`` of every sample, shape of the samples
    n_unique: Array


class _Networks(NamedTuple):
    actor: networks.Actor
    critic: networks.Critic


def _networks(cfg: TrainConfig) -> _Networks:
    return _Networks(*networks.make_networks(cfg.env, cfg.actor_hidden, cfg.critic_width))


# ----------------------------------------------------------------------------- returns


def discounted_returns(rewards: Array, live: Array, discount) -> Array:
    """Monte-Carlo returns to go, Q_t = r_t + discount Q_{t+1}, of padded episodes.

    Args:
        rewards: (episodes, steps) rewards; entries where ``live`` is false are ignored.
        live: (episodes, steps) whether each step belongs to its episode (a prefix).
        discount: the discount.

    Returns:
        (episodes, steps) returns, 0 where not live.
    """
    def backward(following, step):
        reward, alive = step
        value = jnp.where(alive, reward + discount * following, 0.0)
        return value, value

    _, returns = lax.scan(backward, jnp.zeros(rewards.shape[0]), (rewards.T, live.T),
                          reverse=True)
    return returns.T


def gae(rewards: Array, values: Array, next_values: Array, dones: Array, discount,
        lam) -> tuple[Array, Array]:
    """Generalised advantage estimates over a (steps, envs) batch of auto-reset episodes.

    Args:
        rewards, values: (steps, envs): r_t and V(s_t).
        next_values: (steps, envs): V(s_{t+1}) (ignored where the episode ended at t).
        dones: (steps, envs): the episode ended with step t (terminated or truncated).
        discount: gamma.
        lam: GAE lambda.

    Returns:
        (advantages, value targets = advantages + values).
    """
    carry_on = 1.0 - dones.astype(jnp.float32)
    deltas = rewards + discount * next_values * carry_on - values

    def backward(following, step):
        delta, keep = step
        advantage = delta + discount * lam * keep * following
        return advantage, advantage

    _, advantages = lax.scan(backward, jnp.zeros_like(values[0]), (deltas, carry_on),
                             reverse=True)
    return advantages, advantages + values


# ----------------------------------------------------------------------------- cells


def _loop_count(count: Array, axes) -> Array:
    """A trip count shared by all seeds (so vmap keeps the loop unbatched)."""
    return count if axes is None else lax.pmax(count, axes)


def _index_cells(cells: Array, valid: Array, cfg: TrainConfig) -> _CellIndex:
    n_cells, chunk = cfg.env.n_cells, cfg.row_chunk
    size = chunk * math.ceil(min(cells.size, n_cells + 1) / chunk)
    keyed = jnp.where(valid, cells, n_cells)
    # Cell indices are small integers: mark the visited ones instead of sorting the samples.
    visited = jnp.zeros(n_cells + 1, bool).at[keyed].set(True).at[n_cells].set(False)
    (unique,) = jnp.nonzero(visited, size=size, fill_value=n_cells)
    position = jnp.cumsum(visited) - 1
    inverse = jnp.where(valid, position[keyed], size - 1)
    return _CellIndex(unique.astype(jnp.int32), inverse, jnp.sum(visited))


def _chunk_of(array: Array, index: Array, chunk: int) -> Array:
    return lax.dynamic_slice_in_dim(array, index * chunk, chunk)


def _over_chunks(n_unique: Array, cfg: TrainConfig, axes, body, initial):
    chunks = _loop_count((n_unique + cfg.row_chunk - 1) // cfg.row_chunk, axes)
    return lax.fori_loop(0, chunks, body, initial)


def _gather(variables, cells: Array, n_cells: int):
    rows = jnp.take(networks.table(variables), jnp.minimum(cells, n_cells - 1), axis=0)
    return networks.with_table(variables, rows)


def _values(critic: networks.Critic, variables, index: _CellIndex, cfg: TrainConfig,
            axes) -> Array:
    """V of every distinct cell of ``index``, computed chunk by chunk."""
    chunk = cfg.row_chunk
    on_rows = critic.clone(n_cells=chunk)

    def body(i, values):
        cells = _chunk_of(index.cells, i, chunk)
        chunk_values = on_rows.apply(_gather(variables, cells, cfg.env.n_cells),
                                     jnp.arange(chunk))
        return lax.dynamic_update_slice_in_dim(values, chunk_values, i * chunk, 0)

    return _over_chunks(index.n_unique, cfg, axes, body, jnp.zeros(index.cells.shape))


def _aggregate(index: _CellIndex, actions: Array, valid: Array, actor_weight: Array,
               advantages: Array, value_weight: Array, targets: Array, old_log_prob,
               n_headings: int) -> CellBatch:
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
    )


# ----------------------------------------------------------------------------- losses


def _chunk_loss(actor_rows, critic_rows, data: CellBatch, nets: _Networks,
                cfg: TrainConfig) -> Array:
    """Actor loss + critic loss of one chunk of distinct cells (the networks' variables are
    restricted to the chunk's rows; the two losses share no parameters)."""
    cells = jnp.arange(data.cells.shape[0])
    log_probs = jax.nn.log_softmax(nets.actor.apply(actor_rows, cells))
    if cfg.mode == "paper":
        surrogate = log_probs * (data.advantage_pos + data.advantage_neg)
    else:
        # Per sample min(r A, clip(r) A) = A min(r, 1 + eps) for A > 0, A max(r, 1 - eps)
        # for A < 0; r is shared by all samples of a (cell, action) pair.
        ratio = jnp.exp(log_probs - data.old_log_prob)
        surrogate = (jnp.minimum(ratio, 1.0 + cfg.clip_eps) * data.advantage_pos
                     + jnp.maximum(ratio, 1.0 - cfg.clip_eps) * data.advantage_neg)
    entropy = -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)
    actor_loss = -jnp.sum(surrogate) - cfg.entropy_coef * jnp.sum(data.entropy_weight * entropy)
    values = nets.critic.apply(critic_rows, cells)
    # sum_j w_j (V - Q_j)^2 = W V^2 - 2 V sum_j w_j Q_j + a constant.
    critic_loss = jnp.sum(data.value_weight * values**2 - 2.0 * data.value_moment * values)
    return actor_loss + critic_loss


def _chunk_gradients(actor_params, critic_params, batch: CellBatch, i: Array,
                     nets: _Networks, cfg: TrainConfig):
    """(cells of chunk i, actor gradient, critic gradient); tables restricted to the chunk."""
    chunk = cfg.row_chunk
    data = jax.tree.map(lambda x: _chunk_of(x, i, chunk), batch._replace(n_unique=None))
    on_rows = _Networks(nets.actor.clone(n_cells=chunk), nets.critic.clone(n_cells=chunk))
    gradient = jax.grad(_chunk_loss, argnums=(0, 1))
    actor_grad, critic_grad = gradient(
        _gather(actor_params, data.cells, cfg.env.n_cells),
        _gather(critic_params, data.cells, cfg.env.n_cells), data, on_rows, cfg,
    )
    return data.cells, actor_grad, critic_grad


def cell_gradients(nets: _Networks, actor_params, critic_params, batch: CellBatch,
                   cfg: TrainConfig, axes=None):
    """The full (dense) gradients of the batch loss with respect to both networks.

    Args:
        nets: the (actor, critic) modules.
        actor_params, critic_params: their variables.
        batch: the samples, summed per cell.
        cfg: the configuration (mode, clip, entropy, chunk size).
        axes: vmap axis names shared by the seeds, or None.

    Returns:
        (actor gradient, critic gradient), shaped like the variables.
    """
    def body(i, totals):
        cells, *grads = _chunk_gradients(actor_params, critic_params, batch, i, nets, cfg)
        return _both(lambda total, grad: _add_rows(total, grad, cells), totals, grads)

    zeros = tuple(jax.tree.map(jnp.zeros_like, p) for p in (actor_params, critic_params))
    return _over_chunks(batch.n_unique, cfg, axes, body, zeros)


def _add_rows(total, grad, cells: Array):
    shared = jax.tree.map(jnp.add, networks.without_table(total), networks.without_table(grad))
    rows = networks.table(total).at[cells].add(networks.table(grad), mode="drop")
    return networks.with_table(shared, rows)


# ----------------------------------------------------------------------------- optimiser


def _both(fn, *pairs) -> tuple:
    """``fn`` applied to the actor's and to the critic's entries of ``pairs``."""
    return tuple(fn(*args) for args in zip(*pairs, strict=True))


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


def _init_network(module, key: Array, cfg: TrainConfig) -> NetworkState:
    params = module.init(key, jnp.zeros((), jnp.int32))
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


def _lazy_rows(state: NetworkState, cells: Array, row_grads: Array, scale: Array,
               learning_rate, n_cells: int) -> NetworkState:
    """Adam on the table rows of ``cells`` only (optax's Adam applied to the gathered rows)."""
    mu, nu = state.table_moments
    rows = jnp.minimum(cells, n_cells - 1)
    row_state = optax.ScaleByAdamState(count=state.adam.count, mu=mu[rows], nu=nu[rows])
    updates, row_state = _ADAM.update(row_grads * scale, row_state)
    kernel = networks.table(state.params)
    kernel = kernel.at[cells].set(kernel[rows] - learning_rate * updates, mode="drop")
    moments = (mu.at[cells].set(row_state.mu, mode="drop"),
               nu.at[cells].set(row_state.nu, mode="drop"))
    return state._replace(params=networks.with_table(state.params, kernel),
                          table_moments=moments)


def _optimise(nets: _Networks, actor: NetworkState, critic: NetworkState, batch: CellBatch,
              cfg: TrainConfig, axes) -> tuple[NetworkState, NetworkState]:
    """One Adam step of both networks on the batch."""
    rates = _learning_rates(cfg, actor.adam.count)
    if cfg.row_updates == "dense":
        grads = cell_gradients(nets, actor.params, critic.params, batch, cfg, axes)
        return _both(lambda s, g, lr: _dense_step(s, g, lr, cfg), (actor, critic), grads, rates)

    n_cells = cfg.env.n_cells
    shared_zeros = tuple(jax.tree.map(jnp.zeros_like, networks.without_table(s.params))
                         for s in (actor, critic))

    def gradients(states, i):
        return _chunk_gradients(states[0].params, states[1].params, batch, i, nets, cfg)

    def apply_rows(states, cells, grads, scales):
        return _both(lambda s, g, scale, lr: _lazy_rows(s, cells, networks.table(g), scale, lr,
                                                        n_cells), states, grads, scales, rates)

    def add_shared(totals, grads):
        return _both(lambda t, g: jax.tree.map(jnp.add, t, networks.without_table(g)),
                     totals, grads)

    if cfg.max_grad_norm is None:
        def body(i, carry):
            states, totals = carry
            cells, *grads = gradients(states, i)
            return apply_rows(states, cells, grads, (1.0, 1.0)), add_shared(totals, grads)

        states, shared = _over_chunks(batch.n_unique, cfg, axes, body,
                                      ((actor, critic), shared_zeros))
        scales = (1.0, 1.0)
    else:
        # The clip needs the global norm before any row moves: a first pass sums the norms.
        def measure(i, carry):
            totals, row_norms = carry
            _, *grads = gradients((actor, critic), i)
            row_norms = _both(lambda n, g: n + _squared_norm(networks.table(g)), row_norms, grads)
            return add_shared(totals, grads), row_norms

        shared, row_norms = _over_chunks(batch.n_unique, cfg, axes, measure,
                                         (shared_zeros, (jnp.float32(0.0), jnp.float32(0.0))))
        scales = _both(lambda n, s: _clip_scale(n + _squared_norm(s), cfg), row_norms, shared)

        def body(i, states):
            cells, *grads = gradients(states, i)
            return apply_rows(states, cells, grads, scales)

        states = _over_chunks(batch.n_unique, cfg, axes, body, (actor, critic))

    def shared_step(state, grads, scale, lr):
        shared_params = networks.without_table(state.params)
        grads = jax.tree.map(lambda g: g * scale, grads)
        shared_params, adam = _adam_apply(shared_params, grads, state.adam, lr)
        params = networks.with_table(shared_params, networks.table(state.params))
        return state._replace(params=params, adam=adam)

    return _both(shared_step, states, shared, scales, rates)


# ----------------------------------------------------------------------------- rollouts


def _sample_from(key: Array, log_probs: Array) -> tuple[Array, Array]:
    """Samples one action per row of ``log_probs`` (by inverse CDF: one uniform per row)."""
    cumulative = jnp.cumsum(jnp.exp(log_probs), axis=-1)
    uniform = jax.random.uniform(key, log_probs.shape[:-1] + (1,)) * cumulative[..., -1:]
    action = jnp.minimum(jnp.sum(cumulative < uniform, axis=-1), log_probs.shape[-1] - 1)
    log_prob = jnp.take_along_axis(log_probs, action[..., None], -1)[..., 0]
    return action.astype(jnp.int32), log_prob


def _sample(key: Array, actor: networks.Actor, params, obs: Array) -> tuple[Array, Array]:
    return _sample_from(key, jax.nn.log_softmax(actor.apply(params, obs)))


class Episodes(NamedTuple):
    """Paper mode's K complete episodes, padded to ``max_steps``.

    Attributes:
        cells: (K, max_steps) the observed cell before each step (0 after the end).
        actions: (K, max_steps) the actions taken (0 after the end).
        rewards: (K, max_steps) the rewards (0 after the end).
        lengths: (K,) steps of each episode.
        arrived: (K,) whether it reached the target.
        iterations: steps the slots were stepped (the same for all slots).
    """

    cells: Array
    actions: Array
    rewards: Array
    lengths: Array
    arrived: Array
    iterations: Array


def paper_rollout(key: Array, actor: networks.Actor, params, cfg: TrainConfig,
                  axes=None) -> Episodes:
    """Runs ``episodes_per_update`` complete episodes in ``paper_slots`` parallel slots.

    A slot whose episode ends starts the next unstarted one, so the loop runs about
    sum(lengths) / slots steps; a slot with nothing left to run idles.
    """
    env_params = cfg.env
    episodes, slots, max_steps = cfg.episodes_per_update, cfg.paper_slots, env_params.max_steps
    start_obs, start_state = environment.reset(key, env_params)
    broadcast = functools.partial(jax.tree.map, lambda x: jnp.broadcast_to(x, (slots, *x.shape)))
    step = jax.vmap(environment.step, in_axes=(None, 0, 0, None))

    def keep_going(carry):
        return _loop_count((carry["finished"] < episodes).astype(jnp.int32), axes) > 0

    def body(carry):
        key, action_key = jax.random.split(carry["key"])
        episode, t = carry["episode"], carry["t"]
        active = episode >= 0
        action, _ = _sample(action_key, actor, params, carry["obs"])
        obs, state, reward, terminated, truncated, info = step(
            key, carry["state"], action, env_params
        )
        where = (jnp.where(active, episode, episodes), t)  # idle slots write nowhere
        done = active & (terminated | truncated)
        ended = jnp.where(done, episode, episodes)
        rank = jnp.cumsum(done) - 1
        following = carry["started"] + rank
        episode = jnp.where(done, jnp.where(following < episodes, following, -1), episode)
        restart = done | ~active
        return dict(
            key=key,
            state=jax.tree.map(lambda s, n: jnp.where(_rows(restart, n), s, n),
                               broadcast(start_state), state),
            obs=jnp.where(restart, start_obs, obs),
            episode=episode,
            t=jnp.where(restart, 0, t + 1),
            started=jnp.minimum(carry["started"] + jnp.sum(done), episodes),
            finished=carry["finished"] + jnp.sum(done),
            cells=carry["cells"].at[where].set(carry["obs"], mode="drop"),
            actions=carry["actions"].at[where].set(action, mode="drop"),
            rewards=carry["rewards"].at[where].set(reward, mode="drop"),
            lengths=carry["lengths"].at[ended].set(t + 1, mode="drop"),
            arrived=carry["arrived"].at[ended].set(info["arrived"], mode="drop"),
            iterations=carry["iterations"] + 1,
        )

    carry = dict(
        key=key, state=broadcast(start_state), obs=jnp.full(slots, start_obs),
        episode=jnp.arange(slots), t=jnp.zeros(slots, jnp.int32),
        started=jnp.int32(slots), finished=jnp.int32(0),
        cells=jnp.zeros((episodes, max_steps), jnp.int32),
        actions=jnp.zeros((episodes, max_steps), jnp.int32),
        rewards=jnp.zeros((episodes, max_steps)),
        lengths=jnp.zeros(episodes, jnp.int32), arrived=jnp.zeros(episodes, bool),
        iterations=jnp.int32(0),
    )
    carry = lax.while_loop(keep_going, body, carry)
    return Episodes(carry["cells"], carry["actions"], carry["rewards"], carry["lengths"],
                     carry["arrived"], carry["iterations"])


def _rows(mask: Array, like: Array) -> Array:
    return mask.reshape(mask.shape + (1,) * (like.ndim - mask.ndim))


def paper_batch(episodes: Episodes, critic: networks.Critic, critic_params, cfg: TrainConfig,
                axes=None) -> CellBatch:
    """The paper's update targets, summed per cell.

    Q is the discounted return to go, A = Q - V(s); the policy loss
    -(1/K) sum_i sum_t log pi A gives every sample the actor weight 1/K and the critic loss
    (1/K) sum_i (1/T_i) sum_t (V - Q)^2 the critic weight 1/(K T_i). Steps after an
    episode's end carry no weight.

    Args:
        episodes: the K padded episodes.
        critic, critic_params: the value network (evaluated on the distinct cells only).
        cfg: the configuration.
        axes: vmap axis names shared by the seeds, or None.

    Returns:
        The ``CellBatch``.
    """
    n_episodes, max_steps = episodes.cells.shape
    live = jnp.arange(max_steps) < episodes.lengths[:, None]
    index = _index_cells(episodes.cells, live, cfg)
    values_of = _values(critic, critic_params, index, cfg, axes)[index.inverse]
    returns = discounted_returns(episodes.rewards, live, cfg.discount)
    actor_weight = jnp.full(live.shape, 1.0 / n_episodes)
    value_weight = jnp.broadcast_to(
        1.0 / (n_episodes * jnp.maximum(episodes.lengths, 1)[:, None]), live.shape
    )
    return _aggregate(index, episodes.actions, live, actor_weight, returns - values_of,
                      value_weight, returns, None, cfg.env.n_headings)


def _paper_update_batch(key, runner: RunnerState, nets: _Networks, cfg: TrainConfig, axes):
    episodes = paper_rollout(key, nets.actor, runner.actor.params, cfg, axes)
    batch = paper_batch(episodes, nets.critic, runner.critic.params, cfg, axes)
    live = jnp.arange(cfg.env.max_steps) < episodes.lengths[:, None]
    episode_returns = jnp.sum(jnp.where(live, episodes.rewards, 0.0), axis=1)
    stats = UpdateStats(
        episodes=jnp.int32(cfg.episodes_per_update), return_sum=jnp.sum(episode_returns),
        length_sum=jnp.sum(episodes.lengths), arrivals=jnp.sum(episodes.arrived),
        live_steps=jnp.sum(episodes.lengths),
        simulated_steps=episodes.iterations * cfg.paper_slots,
    )
    return batch, runner.pool, stats


def _new_pool(key: Array, cfg: TrainConfig) -> EnvPool:
    obs, state = environment.reset(key, cfg.env)
    n = cfg.n_envs
    return EnvPool(jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), state),
                   jnp.full(n, obs), jnp.zeros(n))


class Transitions(NamedTuple):
    """Fast mode's rollout: (n_steps, n_envs) arrays of auto-resetting episodes.

    Attributes:
        obs: the cell observed before the step.
        actions: the action taken.
        log_probs: its log-probability under the rollout policy.
        rewards: the reward.
        dones: whether the episode ended with this step (the next obs is the start).
        returns: the return of the episode that ended here (0 elsewhere).
        lengths: its length (0 elsewhere).
        arrived: whether it ended at the target.
    """

    obs: Array
    actions: Array
    log_probs: Array
    rewards: Array
    dones: Array
    returns: Array
    lengths: Array
    arrived: Array


def _fast_rollout(key, pool: EnvPool, actor, params, cfg: TrainConfig):
    env_params = cfg.env
    start_obs, start_state = environment.reset(key, env_params)
    step = jax.vmap(environment.step, in_axes=(None, 0, 0, None))
    # n_envs x n_steps forward passes would outnumber the cells: evaluate the policy of every
    # cell once (the parameters do not change during the rollout) and look it up.
    log_policy = jax.nn.log_softmax(actor.apply(params, jnp.arange(env_params.n_cells)))

    def one_step(pool, step_key):
        action, log_prob = _sample_from(step_key, log_policy[pool.obs])
        obs, state, reward, terminated, truncated, info = step(step_key, pool.state, action,
                                                                env_params)
        done = terminated | truncated
        episode_return = pool.episode_return + reward
        record = Transitions(pool.obs, action, log_prob, reward, done,
                              jnp.where(done, episode_return, 0.0),
                              jnp.where(done, state.step, 0), done & info["arrived"])
        state = jax.tree.map(lambda s, n: jnp.where(_rows(done, n), s, n), start_state, state)
        pool = EnvPool(state, jnp.where(done, start_obs, obs),
                       jnp.where(done, 0.0, episode_return))
        return pool, record

    return lax.scan(one_step, pool, jax.random.split(key, cfg.n_steps))


def fast_batch(trans: Transitions, last_obs: Array, critic: networks.Critic, critic_params,
               cfg: TrainConfig, axes=None) -> CellBatch:
    """Fast mode's PPO targets (GAE advantages, value targets), summed per cell.

    Every sample gets the weight 1/(n_steps n_envs) in the policy, entropy and value losses.

    Args:
        trans: the rollout.
        last_obs: (n_envs,) the cells after its last step (for bootstrapping).
        critic, critic_params: the value network (evaluated on the distinct cells only).
        cfg: the configuration.
        axes: vmap axis names shared by the seeds, or None.

    Returns:
        The ``CellBatch``.
    """
    cells = jnp.concatenate([trans.obs, last_obs[None]])
    index = _index_cells(cells, jnp.ones(cells.shape, bool), cfg)
    values = _values(critic, critic_params, index, cfg, axes)[index.inverse]
    advantages, targets = gae(trans.rewards, values[:-1], values[1:], trans.dones,
                              cfg.discount, cfg.gae_lambda)
    if cfg.normalize_advantages:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    weight = jnp.full(advantages.shape, 1.0 / advantages.size)
    return _aggregate(index._replace(inverse=index.inverse[:-1]), trans.actions,
                      jnp.ones(advantages.shape, bool), weight, advantages, weight, targets,
                      trans.log_probs, cfg.env.n_headings)


def _fast_update_batch(key, runner: RunnerState, nets: _Networks, cfg: TrainConfig, axes):
    pool, trans = _fast_rollout(key, runner.pool, nets.actor, runner.actor.params, cfg)
    batch = fast_batch(trans, pool.obs, nets.critic, runner.critic.params, cfg, axes)
    samples = jnp.int32(trans.obs.size)
    stats = UpdateStats(
        episodes=jnp.sum(trans.dones), return_sum=jnp.sum(trans.returns),
        length_sum=jnp.sum(trans.lengths), arrivals=jnp.sum(trans.arrived),
        live_steps=samples, simulated_steps=samples,
    )
    return batch, pool, stats


# ----------------------------------------------------------------------------- training


def _init(key: Array, cfg: TrainConfig) -> RunnerState:
    nets = _networks(cfg)
    key, actor_key, critic_key, pool_key = jax.random.split(key, 4)
    pool = _new_pool(pool_key, cfg) if cfg.mode == "fast" else None
    zero = jnp.int32(0)
    return RunnerState(_init_network(nets.actor, actor_key, cfg),
                       _init_network(nets.critic, critic_key, cfg), pool, key, zero, zero,
                       zero, zero)


def _update(runner: RunnerState, cfg: TrainConfig, axes) -> tuple[RunnerState, UpdateStats]:
    nets = _networks(cfg)
    key, rollout_key = jax.random.split(runner.key)
    collect = _paper_update_batch if cfg.mode == "paper" else _fast_update_batch
    batch, pool, stats = collect(rollout_key, runner, nets, cfg, axes)
    actor, critic = runner.actor, runner.critic
    for _ in range(cfg.n_epochs if cfg.mode == "fast" else 1):
        actor, critic = _optimise(nets, actor, critic, batch, cfg, axes)
    runner = RunnerState(
        actor, critic, pool, key, runner.update + 1, runner.episodes + stats.episodes,
        runner.agent_steps + stats.live_steps, runner.simulated_steps + stats.simulated_steps,
    )
    return runner, stats


def _run(runner: RunnerState, cfg: TrainConfig, n_updates: int, axes):
    """``n_updates`` updates, then one curve point and the greedy trajectory."""
    runner, stats = lax.scan(lambda r, _: _update(r, cfg, axes), runner, None, length=n_updates)
    total = jax.tree.map(jnp.sum, stats)
    greedy = networks.greedy_rollout(_networks(cfg).actor, runner.actor.params, cfg.env)
    episodes = jnp.maximum(total.episodes, 1)

    def nan_if_none(x):
        return jnp.where(total.episodes > 0, x, jnp.nan)

    point = Curves(
        update=runner.update, episodes=runner.episodes, agent_steps=runner.agent_steps,
        mean_return=nan_if_none(total.return_sum / episodes),
        mean_length=nan_if_none(total.length_sum / episodes),
        success_rate=nan_if_none(total.arrivals / episodes),
        live_fraction=total.live_steps / total.simulated_steps,
        greedy_reached=greedy.arrived,
        greedy_time=jnp.where(greedy.arrived, greedy.time, jnp.inf),
    )
    return runner, point, greedy


def make_train(config):
    """The whole training of one seed as a pure function of its key (PureJaxRL style).

    ``jax.jit(jax.vmap(make_train(cfg)))(keys)`` trains ``len(keys)`` seeds in one program,
    with the same results as ``train`` (only ``simulated_steps`` differs). ``train`` runs the
    same updates in chunks (for a progress bar) and is what to call normally; it is also
    faster, because it tells the data-dependent loops that all seeds share one trip count,
    whereas under your own ``vmap`` they run as batched loops that carry every seed's whole
    parameter table through each iteration.

    Args:
        config: a ``TrainConfig`` (or a ``Preset``).

    Returns:
        ``train_one(key) -> (RunnerState, Curves, greedy Trajectory)``.
    """
    cfg = as_config(config)

    def train_one(key: Array):
        runner = _init(key, cfg)

        def chunk(runner, _):
            runner, point, _ = _run(runner, cfg, cfg.curve_every, None)
            return runner, point

        runner, curves = lax.scan(chunk, runner, None, length=cfg.n_updates // cfg.curve_every)
        greedy = networks.greedy_rollout(_networks(cfg).actor, runner.actor.params, cfg.env)
        return runner, curves, greedy

    return train_one


_SEED, _VALUE = "seed", "value"


@functools.partial(jax.jit, static_argnames="mesh")
def _init_seeds(keys: Array, cfg: TrainConfig, mesh) -> RunnerState:
    return sharding.constrain(jax.vmap(_init, in_axes=(0, None))(keys, cfg), mesh)


# The runner is donated: its tables are updated in place instead of copied at every chunk.
@functools.partial(jax.jit, static_argnames=("n_updates", "mesh"), donate_argnums=0)
def _run_seeds(runner: RunnerState, cfg: TrainConfig, n_updates: int, mesh):
    run = functools.partial(_run, n_updates=n_updates, axes=(_SEED,))
    return sharding.constrain(jax.vmap(run, in_axes=(0, None), axis_name=_SEED)(runner, cfg),
                              mesh)


def _stack(configs: tuple[TrainConfig, ...]) -> TrainConfig:
    # Inside jit the leaves are tracers, which the configs' input checks skip.
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *configs)


@functools.partial(jax.jit, static_argnames="mesh")
def _init_sweep(keys: Array, configs: tuple[TrainConfig, ...], mesh) -> RunnerState:
    init = jax.vmap(jax.vmap(_init, in_axes=(0, None)), in_axes=(None, 0))
    return sharding.constrain(init(keys, _stack(configs)), mesh, seed_axis=1)


@functools.partial(jax.jit, static_argnames=("n_updates", "mesh"), donate_argnums=0)
def _run_sweep(runner: RunnerState, configs: tuple[TrainConfig, ...], n_updates: int, mesh):
    run = functools.partial(_run, n_updates=n_updates, axes=(_VALUE, _SEED))
    over_seeds = jax.vmap(run, in_axes=(0, None), axis_name=_SEED)
    outputs = jax.vmap(over_seeds, in_axes=(0, 0), axis_name=_VALUE)(runner, _stack(configs))
    return sharding.constrain(outputs, mesh, seed_axis=1)


def _seed_keys(seeds: int, key: int) -> Array:
    if isinstance(seeds, bool) or not isinstance(seeds, numbers.Integral) or seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds!r}")
    if isinstance(key, bool) or not isinstance(key, numbers.Integral):
        raise TypeError(f"key must be an integer seed, got {key!r}")
    return jax.random.split(jax.random.key(key), seeds)


def _chunks_to_run(cfg: TrainConfig, done: int, stop_after) -> int:
    left = cfg.n_updates - done
    if stop_after is None:
        return left // cfg.curve_every
    if (isinstance(stop_after, bool) or not isinstance(stop_after, numbers.Integral)
            or stop_after < 1 or stop_after % cfg.curve_every):
        raise ValueError(
            f"stop_after must be a positive multiple of curve_every ({cfg.curve_every}), "
            f"got {stop_after!r}"
        )
    return min(stop_after, left) // cfg.curve_every


def _check_time_limit(time_limit) -> None:
    if time_limit is not None and (isinstance(time_limit, bool) or not isinstance(
            time_limit, numbers.Real) or not time_limit > 0):
        raise ValueError(f"time_limit must be a number of seconds > 0, got {time_limit!r}")


def _drive(run, runner, cfg: TrainConfig, run_cfg, earlier: TrainResult | None, stop_after,
           progress, started: float, time_limit=None):
    """Calls the jitted chunk ``run`` until done, with an optional progress bar.

    ``started`` is the ``time.perf_counter()`` at which the call began (the clock of
    ``wall_seconds`` and ``time_limit``).

    Returns:
        (runner, curves, greedy, wall_seconds), continuing ``earlier``'s curves and clock.
    """
    done = int(np.asarray(sharding.gather(runner.update)).ravel()[0])
    chunks = _chunks_to_run(cfg, done, stop_after)
    bar = None
    if progress:
        from tqdm.auto import tqdm  # only here: the core never needs tqdm

        bar = tqdm(total=cfg.n_updates, initial=done, unit="update", desc="train")
    points, seconds, greedy = [], [], None if earlier is None else earlier.greedy
    clock_offset = 0.0 if earlier is None or not len(earlier.wall_seconds) else float(
        earlier.wall_seconds[-1])
    try:
        for _ in range(chunks):
            runner, point, greedy = run(runner, run_cfg, n_updates=cfg.curve_every)
            point = sharding.gather(point)
            jax.block_until_ready(point)
            seconds.append(clock_offset + time.perf_counter() - started)
            points.append(jax.tree.map(lambda x: x[..., None], point))
            if bar is not None:
                reached = np.asarray(point.greedy_reached)
                bar.set_postfix(reached=f"{reached.sum()}/{reached.size}",
                                median_time=f"{np.median(np.asarray(point.greedy_time)):.4f}",
                                refresh=False)
                bar.update(cfg.curve_every)
            if time_limit is not None and time.perf_counter() - started > time_limit:
                break
    finally:
        if bar is not None:
            bar.close()
    if earlier is not None:
        points.insert(0, earlier.curves)
        seconds = [*np.asarray(earlier.wall_seconds), *seconds]
    # Through the host: the parts may lie on different devices (a run resumed elsewhere).
    curves = jax.tree.map(lambda *xs: jnp.asarray(np.concatenate(xs, axis=-1)),
                          *points) if points else None
    # On several hosts the result is copied to every process, so that saving, evaluating
    # and plotting work there as on one host; on one host it stays where it is.
    runner, greedy = sharding.gather((runner, greedy))
    return runner, curves, greedy, np.asarray(seconds, dtype=np.float64)


def train(config, seeds: int = 20, key: int = 0, progress: bool = True,
          stop_after: int | None = None, time_limit: float | None = None,
          devices=None) -> TrainResult:
    """Trains ``seeds`` independent agents at once, in one compiled program.

    Args:
        config: a ``TrainConfig`` or a ``Preset`` (``apnjax.preset(name, mode=...)``).
        seeds: number of independent seeds (vmapped).
        key: integer seed; seed i uses the i-th key of ``jax.random.split(key, seeds)``.
        progress: show a tqdm progress bar with the greedy paths' status.
        stop_after: stop after this many updates (a multiple of ``curve_every``); continue
            later with ``resume``. None: run all ``n_updates``.
        time_limit: stop after the first chunk of ``curve_every`` updates that ends later
            than this many seconds after the start (None: no limit); continue with
            ``resume``.
        devices: the devices to spread the seeds over (default ``jax.devices()``; see
            ``apnjax.sharding``). The result does not depend on them.

    Returns:
        A ``TrainResult`` with a leading seed axis.

    Raises:
        ValueError, TypeError: invalid ``seeds``, ``key``, ``stop_after`` or ``time_limit``.
    """
    started = time.perf_counter()
    cfg = as_config(config)
    keys = _seed_keys(seeds, key)
    _chunks_to_run(cfg, 0, stop_after)  # checks stop_after before anything compiles
    _check_time_limit(time_limit)
    mesh = sharding.seed_mesh(seeds, devices)
    runner = _init_seeds(sharding.distribute(keys, mesh), cfg, mesh)
    run = functools.partial(_run_seeds, mesh=mesh)
    return TrainResult(cfg, *_drive(run, runner, cfg, cfg, None, stop_after, progress,
                                    started, time_limit))


def resume(result: TrainResult, progress: bool = True, stop_after: int | None = None,
           time_limit: float | None = None, devices=None) -> TrainResult:
    """Continues a (saved and loaded) run towards its ``n_updates``.

    The continuation equals the run that was never interrupted. To train longer than
    planned, replace ``n_updates`` in ``result.config`` first (the learning-rate schedule
    then stretches to the new length).

    Args:
        result: a ``TrainResult`` from ``train``, ``sweep`` or ``apnjax.load``.
        progress: show a progress bar.
        stop_after: stop after this many more updates (a multiple of ``curve_every``).
        time_limit: as for ``train``, in seconds from this call.
        devices: as for ``train`` (need not be the devices of the first part).

    Returns:
        The ``TrainResult`` with the curves of both parts.
    """
    started = time.perf_counter()
    cfg = result.config
    _check_time_limit(time_limit)
    mesh = sharding.seed_mesh(len(result.state.update), devices)
    # A fresh copy: the chunks donate (consume) their input.
    runner = sharding.distribute(result.state, mesh)
    run = functools.partial(_run_seeds, mesh=mesh)
    return TrainResult(cfg, *_drive(run, runner, cfg, cfg, result, stop_after, progress,
                                    started, time_limit))


def sweep(config, seeds: int = 20, key: int = 0, progress: bool = True, devices=None,
          **values) -> list[TrainResult]:
    """Trains every value of the swept settings x ``seeds``, all in one compiled program.

    Example: ``sweep(cfg, k=[0.3, 0.6, 1.0])`` or ``sweep(cfg, actor_lr=[1e-4, 3e-4],
    critic_lr=[2e-4, 6e-4])`` (several swept settings are zipped: run i uses the i-th value
    of each). Result i equals ``train`` with those values and the same ``seeds`` and ``key``.
    Settings that change shapes (grid, dt, batch sizes) are static: loop over them in Python.

    Args:
        config: a ``TrainConfig`` or a ``Preset``.
        seeds, key, progress, devices: as for ``train`` (the seeds are spread over the
            devices; every device runs every swept value).
        **values: sequences of values for any of ``apnjax.config.SWEEPABLE``.

    Returns:
        One ``TrainResult`` per swept value.

    Raises:
        ValueError: an unknown or missing setting, or sequences of different lengths.
    """
    started = time.perf_counter()
    cfg = as_config(config)
    if not values:
        raise ValueError(f"give at least one setting to sweep, one of {', '.join(SWEEPABLE)}")
    unknown = sorted(set(values) - set(SWEEPABLE))
    if unknown:
        raise ValueError(f"cannot sweep {unknown}: sweepable are {', '.join(SWEEPABLE)}")
    lengths = {name: len(v) for name, v in values.items()}
    if len(set(lengths.values())) != 1 or 0 in lengths.values():
        raise ValueError(f"swept sequences must be non-empty and equally long, got {lengths}")
    n_values = next(iter(lengths.values()))
    configs = tuple(replace(cfg, **{name: v[i] for name, v in values.items()})
                    for i in range(n_values))
    mesh = sharding.seed_mesh(seeds, devices)
    keys = sharding.distribute(_seed_keys(seeds, key), mesh)
    runner = _init_sweep(keys, configs, mesh)
    run = functools.partial(_run_sweep, mesh=mesh)
    runner, curves, greedy, seconds = _drive(run, runner, cfg, configs, None, None, progress,
                                             started)
    return [TrainResult(c, *jax.tree.map(lambda x, i=i: x[i], (runner, curves, greedy)), seconds)
            for i, c in enumerate(configs)]


__all__ = [
    "CellBatch", "Curves", "Episodes", "NetworkState", "RunnerState", "TrainResult",
    "Transitions", "cell_gradients", "discounted_returns", "fast_batch", "gae", "make_train",
    "paper_batch", "paper_rollout", "resume", "sweep", "train",
]
