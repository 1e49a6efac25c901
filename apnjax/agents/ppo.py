"""PPO (Schulman et al. 2017) on auto-resetting episodes: the fast recipe's algorithm.

The batch is collected as for ``a2c.A2C`` (``n_envs`` x ``n_steps`` steps, GAE); then
``n_epochs`` full-batch gradient steps of the clipped surrogate
-mean(min(r A, clip(r, 1 - eps, 1 + eps) A)), r = pi(a|s) / pi_old(a|s), with the entropy
bonus and the value loss as in A2C.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax

from apnjax import _checks
from apnjax._pytree import pytree_dataclass, static
from apnjax.agents import rollouts
from apnjax.agents.hyperparameters import VectorisedHyperparameters

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.config import TrainConfig


@pytree_dataclass
class PPO(VectorisedHyperparameters):
    """The hyperparameters of PPO; the shared ones are ``VectorisedHyperparameters``'.

    Attributes:
        clip_eps: the clip range of the probability ratio (> 0).
        n_epochs: full-batch optimisation epochs over each batch.
    """

    name = "PPO"

    clip_eps: Any = 0.2
    n_epochs: int = static(default=2)

    def __post_init__(self):
        super().__post_init__()
        _checks.positive("clip_eps", self.clip_eps)
        _checks.integer_at_least("n_epochs", self.n_epochs, 1)

    @property
    def epochs(self) -> int:
        return self.n_epochs

    @property
    def ratio_clip(self):
        return self.clip_eps

    def new_pool(self, key: jax.Array, cfg: TrainConfig) -> rollouts.EnvPool:
        """The ``n_envs`` episodes that run on from one update to the next."""
        return rollouts.new_pool(key, cfg)

    def collect(self, key: jax.Array, pool, nets, actor_params, critic_params,
                cfg: TrainConfig, axes):
        """``n_envs`` x ``n_steps`` steps, their GAE targets and the rollout's
        log-probabilities (the ratio's denominator)."""
        return rollouts.collect_step_batch(key, pool, nets, actor_params, critic_params, cfg,
                                           axes, keep_log_probs=True)


__all__ = ["PPO"]
