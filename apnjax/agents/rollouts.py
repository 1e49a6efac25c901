"""Rollouts of the stochastic policy and the batches they make, for every algorithm.

``collect_episodes`` runs ``episodes_per_update`` complete episodes in ``episode_slots``
slots (a slot whose episode ends starts the next one, so few simulated steps are dead) and
``monte_carlo_batch`` takes their returns (``episodic_a2c``); ``collect_steps`` steps
``n_envs`` auto-resetting episodes ``n_steps`` times and ``gae_batch`` takes GAE (``a2c``,
``ppo``). Either way the samples end up summed per cell in a ``cell_batch.CellBatch``; with
an observation beyond the cell (``EnvParams.observation``) or continuous headings they are
kept one by one in a ``sample_batch.SampleBatch``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from apnjax import env as environment
from apnjax.agents import cell_batch, networks, policy_head, returns, sample_batch
from apnjax.agents.position_critic import PositionBatch, ValueSamples

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.config import TrainConfig

Array = jax.Array


def episode_start(key: Array, cfg: TrainConfig) -> tuple[Array, environment.EnvState]:
    """Where a training episode starts: the environment's start, or with probability
    ``cfg.algorithm.exploring_starts`` a point drawn uniformly over the domain (outside the target).

    Exploring starts (Sutton & Barto) let episodes begin where the target is easy to find,
    so values spread back from it; they are a departure from the paper, which always starts
    at ``env.start``. Evaluation (the greedy paths) always starts at ``env.start``.

    Returns:
        (obs, state) of the new episode.
    """
    env_params = cfg.env
    obs, state = environment.reset(key, env_params)
    choice_key, point_key = jax.random.split(jax.random.fold_in(key, 1))
    lower = jnp.array([env_params.domain[0], env_params.domain[2]])
    upper = jnp.array([env_params.domain[1], env_params.domain[3]])
    point = lower + jax.random.uniform(point_key, (2,)) * (upper - lower)
    target = environment.episode_target(state, env_params)
    outside_target = jnp.linalg.norm(point - target) > env_params.target_radius
    explore = (jax.random.uniform(choice_key) < cfg.algorithm.exploring_starts) & outside_target
    position = jnp.where(explore, point, state.position)
    state = state._replace(position=position)
    obs = jnp.where(explore, environment.observe(state, env_params), obs)
    return obs, state


def _env_key_axis(env_params) -> int | None:
    return 0 if env_params.stochastic else None


def _env_keys(key: Array, count: int, env_params):
    """Keys for ``count`` vmapped env steps: one each for noisy steps (apart from the key
    of the actions), the one key otherwise (deterministic steps do not read it)."""
    if not env_params.stochastic:
        return key
    return jax.random.split(jax.random.fold_in(key, 3), count)


def _episode_starts(key: Array, cfg: TrainConfig, count: int):
    """``count`` independent ``episode_start`` draws."""
    return jax.vmap(episode_start, in_axes=(0, None))(jax.random.split(key, count), cfg)


def _sample(key: Array, actor: networks.Actor, params, obs: Array,
            env_params) -> tuple[Array, Array]:
    dist = policy_head.distribution(actor.apply(params, obs), env_params)
    return policy_head.sample(key, dist, env_params)


class Episodes(NamedTuple):
    """K complete episodes, padded to ``max_steps``.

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


def collect_episodes(key: Array, actor: networks.Actor, params, cfg: TrainConfig,
                  axes=None) -> Episodes:
    """Runs ``episodes_per_update`` complete episodes in ``episode_slots`` parallel slots.

    A slot whose episode ends starts the next unstarted one, so the loop runs about
    sum(lengths) / slots steps; a slot with nothing left to run idles.
    """
    env_params = cfg.env
    algorithm = cfg.algorithm
    episodes, slots = algorithm.episodes_per_update, algorithm.episode_slots
    max_steps = env_params.max_steps
    # Every episode's start, drawn once: the loop only looks its slot's up.
    starts_obs, starts_state = _episode_starts(jax.random.fold_in(key, 2), cfg, episodes)
    step = jax.vmap(environment.step, in_axes=(_env_key_axis(env_params), 0, 0, None))

    def keep_going(carry):
        return cell_batch.loop_count((carry["finished"] < episodes).astype(jnp.int32), axes) > 0

    def body(carry):
        key, action_key = jax.random.split(carry["key"])
        episode, t = carry["episode"], carry["t"]
        active = episode >= 0
        action, _ = _sample(action_key, actor, params, carry["obs"], env_params)
        obs, state, reward, terminated, truncated, info = step(
            _env_keys(key, slots, env_params), carry["state"], action, env_params
        )
        where = (jnp.where(active, episode, episodes), t)  # idle slots write nowhere
        done = active & (terminated | truncated)
        ended = jnp.where(done, episode, episodes)
        rank = jnp.cumsum(done) - 1
        following = carry["started"] + rank
        episode = jnp.where(done, jnp.where(following < episodes, following, -1), episode)
        restart = done | ~active
        chosen = jnp.clip(episode, 0, episodes - 1)
        start_obs, start_state = starts_obs[chosen], jax.tree.map(lambda x: x[chosen],
                                                                   starts_state)
        obs, state = environment.auto_reset(restart, (start_obs, start_state), (obs, state))
        return dict(
            key=key,
            state=state,
            obs=obs,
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
        key=key, state=jax.tree.map(lambda x: x[:slots], starts_state), obs=starts_obs[:slots],
        episode=jnp.arange(slots), t=jnp.zeros(slots, jnp.int32),
        started=jnp.int32(slots), finished=jnp.int32(0),
        cells=jnp.zeros((episodes, max_steps), jnp.int32),
        actions=jnp.zeros((episodes, max_steps), env_params.action_dtype),
        rewards=jnp.zeros((episodes, max_steps)),
        lengths=jnp.zeros(episodes, jnp.int32), arrived=jnp.zeros(episodes, bool),
        iterations=jnp.int32(0),
    )
    carry = lax.while_loop(keep_going, body, carry)
    return Episodes(carry["cells"], carry["actions"], carry["rewards"], carry["lengths"],
                    carry["arrived"], carry["iterations"])


def monte_carlo_batch(episodes: Episodes, critic: networks.Critic, critic_params, cfg: TrainConfig,
                axes=None) -> cell_batch.CellBatch:
    """The paper's update targets (Algorithm 1), summed per cell (kept per sample with
    continuous headings).

    Q is the discounted return to go, A = Q - V(s); the policy loss
    -(1/K) sum_i sum_t log pi A gives every sample the actor weight 1/K and the critic loss
    (1/K) sum_i (1/T_i) sum_t (V - Q)^2 the critic weight 1/(K T_i). Steps after an
    episode's end carry no weight.

    Args:
        episodes: the K padded episodes.
        critic, critic_params: the value network, read here only for a batch kept per
            sample; a per-cell batch leaves the baseline V to the loss (``CellBatch``).
        cfg: the configuration.
        axes: vmap axis names shared by the seeds, or None.

    Returns:
        The ``cell_batch.CellBatch`` (or ``sample_batch.SampleBatch``).
    """
    n_episodes, max_steps = episodes.cells.shape
    live = jnp.arange(max_steps) < episodes.lengths[:, None]
    index = cell_batch.index_cells(episodes.cells, live, cfg)
    returns_to_go = returns.discounted_returns(episodes.rewards, live, cfg.algorithm.discount)
    actor_weight = jnp.full(live.shape, 1.0 / n_episodes)
    value_weight = jnp.broadcast_to(
        1.0 / (n_episodes * jnp.maximum(episodes.lengths, 1)[:, None]), live.shape
    )
    if sample_batch.per_sample(cfg.env):
        values_of = cell_batch.cell_values(critic, critic_params, index, cfg, axes)[index.inverse]
        return sample_batch.SampleBatch(
            obs=episodes.cells.reshape(-1), actions=episodes.actions.reshape(-1),
            weight=jnp.where(live, actor_weight, 0.0).reshape(-1),
            advantages=jnp.where(live, returns_to_go - values_of, 0.0).reshape(-1),
            targets=returns_to_go.reshape(-1), old_log_prob=None,
            value_weight=jnp.where(live, value_weight, 0.0).reshape(-1))
    # A = Q - V(s): the loss subtracts V where it reads the critic's rows for its update.
    return cell_batch.aggregate(index, episodes.actions, live, actor_weight, returns_to_go,
                                value_weight, returns_to_go, None, cfg.env.n_headings,
                                baseline_pending=True)


class UpdateStats(NamedTuple):
    """What one update saw: sums over the episodes that ended during it."""

    episodes: Array
    return_sum: Array
    length_sum: Array
    arrivals: Array
    live_steps: Array
    simulated_steps: Array


class EnvPool(NamedTuple):
    """The auto-resetting episodes carried from one update to the next."""

    state: environment.EnvState
    obs: Array
    episode_return: Array


def new_pool(key: Array, cfg: TrainConfig) -> EnvPool:
    """``n_envs`` new episodes (see ``episode_start``)."""
    n_envs = cfg.algorithm.n_envs
    obs, state = _episode_starts(key, cfg, n_envs)
    return EnvPool(state, obs, jnp.zeros(n_envs))


class Transitions(NamedTuple):
    """A rollout of auto-resetting episodes: (n_steps, n_envs) arrays of auto-resetting episodes.

    Attributes:
        obs: the cell observed before the step.
        actions: the action taken.
        log_probs: its log-probability under the rollout policy.
        rewards: the reward.
        dones: whether the episode ended with this step (the next obs is the start).
        returns: the return of the episode that ended here (0 elsewhere).
        lengths: its length (0 elsewhere).
        arrived: whether it ended at the target.
        positions: (n_steps, n_envs, 2) where the step started, kept for a critic of the
            position (``critic_input="position"``); None otherwise.
    """

    obs: Array
    actions: Array
    log_probs: Array
    rewards: Array
    dones: Array
    returns: Array
    lengths: Array
    arrived: Array
    positions: Any = None


def collect_steps(key: Array, pool: EnvPool, actor: networks.Actor, params,
                 cfg: TrainConfig) -> tuple[EnvPool, Transitions]:
    """Steps the pool's ``n_envs`` episodes ``n_steps`` times, restarting those that end.

    Returns:
        (the pool after the last step, the ``Transitions``).
    """
    env_params, n_envs, n_steps = cfg.env, cfg.algorithm.n_envs, cfg.algorithm.n_steps
    keep_positions = cfg.critic_input == "position"
    step = jax.vmap(environment.step, in_axes=(_env_key_axis(env_params), 0, 0, None))
    if env_params.sees_cell and n_envs * n_steps >= env_params.n_cells:
        # More forward passes than cells: evaluate the policy of every cell once (the
        # parameters do not change during the rollout) and look it up.
        table = policy_head.distribution(actor.apply(params, jnp.arange(env_params.n_cells)),
                                         env_params)

        def policy(obs):
            return table[obs]
    else:
        def policy(obs):
            return policy_head.distribution(actor.apply(params, obs), env_params)

    def one_step(pool, drawn):
        noise, env_keys, (start_obs, start_state) = drawn
        action, log_prob = policy_head.sample_with(noise, policy(pool.obs), env_params)
        obs, state, reward, terminated, truncated, info = step(
            env_keys, pool.state, action, env_params)
        done = terminated | truncated
        episode_return = pool.episode_return + reward
        record = Transitions(pool.obs, action, log_prob, reward, done,
                              jnp.where(done, episode_return, 0.0),
                              jnp.where(done, state.step, 0), done & info["arrived"],
                              pool.state.position if keep_positions else None)
        obs, state = environment.auto_reset(done, (start_obs, start_state), (obs, state))
        pool = EnvPool(state, obs, jnp.where(done, 0.0, episode_return))
        return pool, record

    def window(step_key):
        """What step ``step_key`` draws: the actions' random numbers, the env steps' keys and
        the starts of the episodes that end there. Drawn for the whole window at once before
        the scan (the same numbers as drawn step by step): one batched PRNG call each instead
        of one per step, whose loops of small kernels dominated the cost of long windows."""
        return (policy_head.draw(step_key, (n_envs,), env_params),
                _env_keys(step_key, n_envs, env_params),
                _episode_starts(jax.random.fold_in(step_key, 1), cfg, n_envs))

    return lax.scan(one_step, pool, jax.vmap(window)(jax.random.split(key, n_steps)))


def gae_batch(trans: Transitions, last_obs: Array, critic: networks.Critic, critic_params,
              cfg: TrainConfig, axes=None, keep_log_probs: bool = True,
              last_positions: Array | None = None):
    """GAE advantages and value targets, summed per cell (with the rollout's
    log-probabilities if ``keep_log_probs``: PPO's ratio needs them).

    Every sample gets the weight 1/(n_steps n_envs) in the policy, entropy and value losses.

    Args:
        trans: the rollout.
        last_obs: (n_envs,) the cells after its last step (for bootstrapping).
        critic, critic_params: the value network (evaluated on the distinct cells only, or
            at the positions for a critic of the position).
        cfg: the configuration.
        axes: vmap axis names shared by the seeds, or None.
        keep_log_probs: keep the rollout's log-probabilities (PPO).
        last_positions: (n_envs, 2) the positions after the last step (a critic of the
            position bootstraps from them).

    Returns:
        The ``cell_batch.CellBatch`` (a ``sample_batch.SampleBatch`` for a sense vector or
        continuous headings; a ``position_critic.PositionBatch`` for a critic of the
        position).
    """
    by_position = cfg.critic_input == "position"
    observed = jnp.concatenate([trans.obs, last_obs[None]])
    if by_position:
        positions = networks.unit_position(
            jnp.concatenate([trans.positions, last_positions[None]]), cfg.env)
        values = critic.apply(critic_params, positions)
        index = cell_batch.index_cells(trans.obs, jnp.ones(trans.obs.shape, bool), cfg)
    elif not cfg.env.sees_cell:
        values = critic.apply(critic_params, observed)
    else:
        index = cell_batch.index_cells(observed, jnp.ones(observed.shape, bool), cfg)
        values = cell_batch.cell_values(critic, critic_params, index, cfg, axes)[index.inverse]
        index = index._replace(inverse=index.inverse[:-1])
    advantages, targets = returns.gae(trans.rewards, values[:-1], values[1:], trans.dones,
                                      cfg.algorithm.discount, cfg.algorithm.gae_lambda)
    if cfg.algorithm.normalize_advantages:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    weight = jnp.full(advantages.shape, 1.0 / advantages.size)
    old_log_prob = trans.log_probs if keep_log_probs else None
    if sample_batch.per_sample(cfg.env):
        return sample_batch.SampleBatch(
            obs=trans.obs.reshape((-1, *trans.obs.shape[2:])), actions=trans.actions.reshape(-1),
            weight=weight.reshape(-1), advantages=advantages.reshape(-1),
            targets=targets.reshape(-1),
            old_log_prob=None if old_log_prob is None else old_log_prob.reshape(-1))
    every = jnp.ones(advantages.shape, bool)
    if by_position:
        # The cell batch trains the actor alone: its value weights are zero.
        actor = cell_batch.aggregate(index, trans.actions, every, weight, advantages,
                                     jnp.zeros_like(weight), targets, old_log_prob,
                                     cfg.env.n_headings)
        return PositionBatch(actor, ValueSamples(positions[:-1].reshape(-1, 2),
                                                 targets.reshape(-1), weight.reshape(-1)))
    return cell_batch.aggregate(index, trans.actions, every, weight, advantages, weight,
                                targets, old_log_prob, cfg.env.n_headings)


def collect_step_batch(key: Array, pool: EnvPool, nets: cell_batch.Networks, actor_params,
                       critic_params, cfg: TrainConfig, axes, keep_log_probs: bool):
    """One update's data on auto-resetting episodes: ``collect_steps``, then ``gae_batch``.

    Returns:
        (``cell_batch.CellBatch``, the pool after the last step, ``UpdateStats``).
    """
    pool, trans = collect_steps(key, pool, nets.actor, actor_params, cfg)
    batch = gae_batch(trans, pool.obs, nets.critic, critic_params, cfg, axes, keep_log_probs,
                      pool.state.position)
    samples = jnp.int32(trans.obs.size)
    stats = UpdateStats(
        episodes=jnp.sum(trans.dones), return_sum=jnp.sum(trans.returns),
        length_sum=jnp.sum(trans.lengths), arrivals=jnp.sum(trans.arrived),
        live_steps=samples, simulated_steps=samples,
    )
    return batch, pool, stats


__all__ = ["EnvPool", "Episodes", "Transitions", "UpdateStats", "collect_episodes",
           "collect_step_batch", "collect_steps", "episode_start", "gae_batch",
           "monte_carlo_batch", "new_pool"]
