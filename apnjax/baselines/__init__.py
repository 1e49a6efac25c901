"""Classical baselines the learned paths are compared with (SI section D).

``planners``: Dijkstra and A* on a lattice with the SI's temporal edge cost, their paths
flown in the true field. ``qlearning``: tabular Q-learning on the environment, one jitted
program vmapped over seeds (``qlearning.train``).
"""

from apnjax.baselines import planners, qlearning
from apnjax.baselines.planners import PlanResult, astar, dijkstra, plan, plan_env

__all__ = ["PlanResult", "astar", "dijkstra", "plan", "plan_env", "planners", "qlearning"]
