"""PPO (Schulman et al. 2017) on auto-resetting episodes: the fast recipe's algorithm.

The batch is collected as for ``a2c.A2C`` (``n_envs`` x ``n_steps`` steps, GAE, by
``VectorisedHyperparameters.collect``, which keeps the rollout's log-probabilities); then
``n_epochs`` full-batch gradient steps of the clipped surrogate
-mean(min(r A, clip(r, 1 - eps, 1 + eps) A)), r = pi(a|s) / pi_old(a|s), with the entropy
bonus and the value loss as in A2C.
"""

from __future__ import annotations

from typing import Any

from apnjax import _checks
from apnjax._pytree import pytree_dataclass, static
from apnjax.agents.hyperparameters import VectorisedHyperparameters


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


__all__ = ["PPO"]
