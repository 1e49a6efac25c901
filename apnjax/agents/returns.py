"""Returns and advantages of padded episodes and of auto-resetting batches."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array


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


__all__ = ["discounted_returns", "gae"]
