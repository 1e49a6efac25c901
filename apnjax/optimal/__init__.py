"""Optimal references: exact Zermelo solutions, a Hamilton-Jacobi ground truth for any field,
a certified (flown) optimum from several methods, the optimum under noise (``stochastic``),
the fastest policies the discretisation allows (``step_policy``: one heading held per step;
``cell_policy``: one heading per cell), and the optimality gap of a path.

``hj`` needs the ``hj-reachability`` package, imported only when ``hj`` runs.
"""

from apnjax.optimal.certification import CertifiedSolution, certified
from apnjax.optimal.discretisation import CellPolicy, cell_policy
from apnjax.optimal.gap import OptimalityGap, optimality_gap
from apnjax.optimal.hamilton_jacobi import ACCURACIES, HJSolution, hj
from apnjax.optimal.markov_chain import StochasticSolution, stochastic
from apnjax.optimal.sampled_data import StepPolicy, step_policy
from apnjax.optimal.zermelo import ExactSolution, exact

__all__ = [
    "ACCURACIES",
    "CellPolicy",
    "CertifiedSolution",
    "ExactSolution",
    "HJSolution",
    "OptimalityGap",
    "StepPolicy",
    "StochasticSolution",
    "cell_policy",
    "certified",
    "exact",
    "hj",
    "optimality_gap",
    "step_policy",
    "stochastic",
]
