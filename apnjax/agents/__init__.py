"""Agents: the actor and critic networks of the paper (row-lookup first layer)."""

from apnjax.agents.networks import Actor, CellDense, Critic, greedy_rollout, make_networks

__all__ = ["Actor", "CellDense", "Critic", "greedy_rollout", "make_networks"]
