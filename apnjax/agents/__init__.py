"""Agents: the paper's networks and how they learn.

``networks`` (actor and critic with a row-lookup first layer), ``rollouts`` (the stochastic
policy's episodes and the batches they make), ``returns`` (Monte-Carlo returns, GAE),
``cell_batch`` (a batch summed per distinct cell; gradients row by row), ``optimiser``
(optax's Adam, dense or on the visited rows) and ``row_adam`` (the row Adam as an optax
transformation). ``apnjax.train`` puts them together.
"""

from apnjax.agents.networks import Actor, CellDense, Critic, greedy_rollout, make_networks

__all__ = ["Actor", "CellDense", "Critic", "greedy_rollout", "make_networks"]
