"""Synchronous A2C on auto-resetting episodes (the PureJaxRL / A2C-paper shape).

Each update steps ``n_envs`` auto-resetting episodes ``n_steps`` times with the stochastic
policy, estimates advantages with GAE (bootstrapping from the critic at the batch's end),
and takes one gradient step of each network on the plain policy gradient
-mean(log pi(a|s) A) minus the entropy bonus, and on the value loss mean((V - target)^2).
No ratio, no clipping, no second pass over the batch: what ``ppo.PPO`` adds.
"""

from __future__ import annotations

from apnjax._pytree import pytree_dataclass
from apnjax.agents.hyperparameters import VectorisedHyperparameters


@pytree_dataclass
class A2C(VectorisedHyperparameters):
    """The hyperparameters of synchronous A2C (all shared: see ``VectorisedHyperparameters``,
    which also collects its batches, and ``Hyperparameters``)."""

    name = "A2C"


__all__ = ["A2C"]
