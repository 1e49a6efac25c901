"""The paper's algorithm: A2C on complete episodes with Monte-Carlo returns (SI Algorithm 1).

Each update collects ``episodes_per_update`` complete episodes with the stochastic policy.
Q is the discounted Monte-Carlo return to go, the advantage is A = Q - V(s), the policy loss
-(1/K) sum_i sum_t log pi(a_t|s_t) A_t and the critic loss
(1/K) sum_i (1/T_i) sum_t (V(s_t) - Q_t)^2, one step of each network's Adam per update
(paper: 1e-4 for the actor, 2e-4 for the critic). The paper does not give its discount; the
default is 0.99 (with 1.0 on linear-I, leaving the domain at once costs about what wandering
until the episode limit does, and every seed converged to it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from apnjax import _checks
from apnjax._pytree import pytree_dataclass, static
from apnjax.agents import rollouts
from apnjax.agents.hyperparameters import Hyperparameters

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.config import TrainConfig


@pytree_dataclass
class EpisodicA2C(Hyperparameters):
    """The hyperparameters of the paper's A2C; the shared ones are ``Hyperparameters``'.

    Attributes:
        episodes_per_update: complete episodes per update (K; paper: 10).
        episode_slots: episodes simulated side by side; a slot whose episode ends starts
            the next of the K (1 <= episode_slots <= episodes_per_update). Fewer slots waste
            fewer steps on slots that wait for the longest episode; 2 was fastest on linear-I.
        row_chunk: as ``Hyperparameters``'; 16 here, where a batch of K episodes visits a few
            hundred cells (the fastest of 8-64 with the paper's critic, BENCHMARKS.md).
    """

    name = "episodic A2C"

    episodes_per_update: int = static(default=10)
    episode_slots: int = static(default=2)
    row_chunk: int = static(default=16)

    def __post_init__(self):
        super().__post_init__()
        for name in ("episodes_per_update", "episode_slots"):
            _checks.integer_at_least(name, getattr(self, name), 1)
        if self.episode_slots > self.episodes_per_update:
            raise ValueError(
                f"episode_slots must be between 1 and episodes_per_update "
                f"({self.episodes_per_update}), got {self.episode_slots}"
            )

    def new_pool(self, key: jax.Array, cfg: TrainConfig):
        """Nothing runs between updates: every update starts fresh episodes."""
        return None

    def collect(self, key: jax.Array, pool, nets, actor_params, critic_params,
                cfg: TrainConfig, axes):
        """K complete episodes and their Monte-Carlo targets.

        Returns:
            (``cell_batch.CellBatch``, the pool (None), ``rollouts.UpdateStats``).
        """
        episodes = rollouts.collect_episodes(key, nets.actor, actor_params, cfg, axes)
        batch = rollouts.monte_carlo_batch(episodes, nets.critic, critic_params, cfg, axes)
        live = jnp.arange(cfg.env.max_steps) < episodes.lengths[:, None]
        stats = rollouts.UpdateStats(
            episodes=jnp.int32(self.episodes_per_update),
            return_sum=jnp.sum(jnp.where(live, episodes.rewards, 0.0)),
            length_sum=jnp.sum(episodes.lengths), arrivals=jnp.sum(episodes.arrived),
            live_steps=jnp.sum(episodes.lengths),
            simulated_steps=episodes.iterations * self.episode_slots,
        )
        return batch, None, stats


__all__ = ["EpisodicA2C"]
