"""A batch kept sample by sample, for networks of a sense vector or continuous headings.

A cell-index network's loss over discrete headings can be summed per distinct (cell, action)
pair (``cell_batch``); a network of a continuous observation sees a different input at
every sample, and a continuous heading is a different action at every sample, so there the
loss is the plain weighted sum over the samples: the same policy-gradient or PPO-clipped
surrogate, entropy bonus and value loss as ``cell_batch``'s, and an ordinary dense gradient.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp

from apnjax.agents import policy_head

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.agents.cell_batch import Networks
    from apnjax.config import TrainConfig

Array = jax.Array


class SampleBatch(NamedTuple):
    """One update's samples, flattened.

    Attributes:
        obs: (B, d) the observations (or (B,) cells).
        actions: (B,) the actions taken.
        weight: (B,) each sample's weight in the policy, entropy and value losses.
        advantages: (B,) the advantage estimates.
        targets: (B,) the value targets.
        old_log_prob: (B,) log pi_old(a|s) of the rollout (PPO), or None.
        value_weight: (B,) each sample's weight in the value loss where it differs from
            ``weight`` (the paper's A2C: 1 / (K T_i)), or None.
    """

    obs: Array
    actions: Array
    weight: Array
    advantages: Array
    targets: Array
    old_log_prob: Any
    value_weight: Any = None


def per_sample(env_params) -> bool:
    """Whether an environment's batches are kept sample by sample (a ``SampleBatch``): a
    sense vector is observed, or the headings are continuous."""
    return not env_params.sees_cell or env_params.continuous_headings


def _loss(actor_params, critic_params, batch: SampleBatch, nets: Networks,
          cfg: TrainConfig) -> Array:
    dist = policy_head.distribution(nets.actor.apply(actor_params, batch.obs), cfg.env)
    taken = policy_head.log_prob(dist, batch.actions, cfg.env)
    weighted = batch.weight * batch.advantages
    clip = cfg.algorithm.ratio_clip
    if clip is None:  # the plain policy gradient (A2C)
        surrogate = taken * weighted
    else:
        ratio = jnp.exp(taken - batch.old_log_prob)
        surrogate = jnp.minimum(ratio * weighted,
                                jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * weighted)
    entropy = policy_head.entropy(dist, cfg.env)
    actor_loss = -jnp.sum(surrogate) - cfg.algorithm.entropy_coef * jnp.sum(batch.weight
                                                                           * entropy)
    values = nets.critic.apply(critic_params, batch.obs)
    value_weight = batch.weight if batch.value_weight is None else batch.value_weight
    critic_loss = jnp.sum(value_weight * (values - batch.targets) ** 2)
    return actor_loss + critic_loss


def sample_gradients(nets: Networks, actor_params, critic_params, batch: SampleBatch,
                     cfg: TrainConfig):
    """(actor gradient, critic gradient) of the batch loss; the two share no parameters."""
    return jax.grad(_loss, argnums=(0, 1))(actor_params, critic_params, batch, nets, cfg)


__all__ = ["SampleBatch", "per_sample", "sample_gradients"]
