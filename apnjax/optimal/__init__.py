"""Optimal references: exact Zermelo solutions, a Hamilton-Jacobi ground truth for any field,
and the optimality gap of a path.

``hj`` needs the ``hj-reachability`` package, imported only when ``hj`` runs.
"""

from apnjax.optimal.gap import OptimalityGap, optimality_gap
from apnjax.optimal.hj import ACCURACIES, HJSolution, hj
from apnjax.optimal.zermelo import ExactSolution, exact

__all__ = [
    "ACCURACIES",
    "ExactSolution",
    "HJSolution",
    "OptimalityGap",
    "exact",
    "hj",
    "optimality_gap",
]
