"""Agents: the paper's networks, the three algorithms and the parts they share.

The algorithms, one file and one hyperparameter class each: ``episodic_a2c.EpisodicA2C``
(the paper's A2C: complete episodes, Monte-Carlo returns), ``a2c.A2C`` (synchronous A2C on
auto-resetting episodes with GAE) and ``ppo.PPO``; ``hyperparameters`` holds what they
share. The parts: ``networks`` (actor and critic with a row-lookup first layer),
``rollouts`` (the stochastic policy's episodes and the batches they make), ``returns``
(Monte-Carlo returns, GAE), ``cell_batch`` (a batch summed per distinct cell; gradients row
by row), ``position_critic`` (a critic of the position beside the cell policy),
``optimiser`` (optax's Adam, dense or on the visited rows) and ``row_adam`` (Adam on the
visited rows: lazy, or dense Adam deferred). ``apnjax.train`` puts them together.
"""

from apnjax.agents.a2c import A2C
from apnjax.agents.episodic_a2c import EpisodicA2C
from apnjax.agents.hyperparameters import Hyperparameters, VectorisedHyperparameters
from apnjax.agents.networks import (
    Actor,
    CellDense,
    Critic,
    PositionCritic,
    greedy_rollout,
    make_networks,
)
from apnjax.agents.ppo import PPO

__all__ = ["A2C", "PPO", "Actor", "CellDense", "Critic", "EpisodicA2C", "Hyperparameters",
           "PositionCritic", "VectorisedHyperparameters", "greedy_rollout", "make_networks"]
