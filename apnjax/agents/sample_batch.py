"""A batch kept sample by sample, for networks of a sense vector (not a cell index).

A cell-index network's loss can be summed per distinct cell (``cell_batch``); a network of a
continuous observation sees a different input at every sample, so its loss is the plain
weighted sum over the samples: the same policy-gradient or PPO-clipped surrogate, entropy
bonus and value loss as ``cell_batch``'s, and an ordinary dense gradient.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.agents.cell_batch import Networks
    from apnjax.config import TrainConfig

Array = jax.Array


class SampleBatch(NamedTuple):
    """One update's samples, flattened.

    Attributes:
        obs: (B, d) the observations.
        actions: (B,) the actions taken.
        weight: (B,) each sample's weight in the policy, entropy and value losses.
        advantages: (B,) the advantage estimates.
        targets: (B,) the value targets.
        old_log_prob: (B,) log pi_old(a|s) of the rollout (PPO), or None.
    """

    obs: Array
    actions: Array
    weight: Array
    advantages: Array
    targets: Array
    old_log_prob: Any


def _loss(actor_params, critic_params, batch: SampleBatch, nets: Networks,
          cfg: TrainConfig) -> Array:
    log_probs = jax.nn.log_softmax(nets.actor.apply(actor_params, batch.obs))
    taken = jnp.take_along_axis(log_probs, batch.actions[:, None], axis=-1)[:, 0]
    weighted = batch.weight * batch.advantages
    clip = cfg.algorithm.ratio_clip
    if clip is None:  # the plain policy gradient (A2C)
        surrogate = taken * weighted
    else:
        ratio = jnp.exp(taken - batch.old_log_prob)
        surrogate = jnp.minimum(ratio * weighted,
                                jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * weighted)
    entropy = -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)
    actor_loss = -jnp.sum(surrogate) - cfg.algorithm.entropy_coef * jnp.sum(batch.weight
                                                                           * entropy)
    values = nets.critic.apply(critic_params, batch.obs)
    critic_loss = jnp.sum(batch.weight * (values - batch.targets) ** 2)
    return actor_loss + critic_loss


def sample_gradients(nets: Networks, actor_params, critic_params, batch: SampleBatch,
                     cfg: TrainConfig):
    """(actor gradient, critic gradient) of the batch loss; the two share no parameters."""
    return jax.grad(_loss, argnums=(0, 1))(actor_params, critic_params, batch, nets, cfg)


__all__ = ["SampleBatch", "sample_gradients"]
