"""Synchronous A2C on auto-resetting episodes (the PureJaxRL / A2C-paper shape).

Each update steps ``n_envs`` auto-resetting episodes ``n_steps`` times with the stochastic
policy, estimates advantages with GAE (bootstrapping from the critic at the batch's end),
and takes one gradient step of each network on the plain policy gradient
-mean(log pi(a|s) A) minus the entropy bonus, and on the value loss mean((V - target)^2).
No ratio, no clipping, no second pass over the batch: what ``ppo.PPO`` adds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax

from apnjax._pytree import pytree_dataclass
from apnjax.agents import rollouts
from apnjax.agents.hyperparameters import VectorisedHyperparameters

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.config import TrainConfig


@pytree_dataclass
class A2C(VectorisedHyperparameters):
    """The hyperparameters of synchronous A2C (all shared: see ``VectorisedHyperparameters``
    and ``Hyperparameters``)."""

    name = "A2C"

    def new_pool(self, key: jax.Array, cfg: TrainConfig) -> rollouts.EnvPool:
        """The ``n_envs`` episodes that run on from one update to the next."""
        return rollouts.new_pool(key, cfg)

    def collect(self, key: jax.Array, pool, nets, actor_params, critic_params,
                cfg: TrainConfig, axes):
        """``n_envs`` x ``n_steps`` steps and their GAE targets (see ``rollouts``)."""
        return rollouts.collect_step_batch(key, pool, nets, actor_params, critic_params, cfg,
                                           axes, keep_log_probs=False)


__all__ = ["A2C"]
