"""pgjax.lecture: the lecture's own algorithms, one module each (imports pgjax.core only).

``backprop`` (§11.1, back-propagation as modules), ``lqr`` (§11.2-11.3, LQR from gradients and
Riccati; policy gradients of linear policies), ``ddp`` (DDP/iLQR), ``exact`` (exact J, ∇J and
state distributions of tabular MDPs) and ``cpi`` (§11.11, conservative policy iteration).
"""
from pgjax.lecture import backprop, cpi, ddp, exact, lqr
from pgjax.lecture.exact import TabularMDP, random_mdp
from pgjax.lecture.lqr import LQRProblem

__all__ = ["backprop", "lqr", "ddp", "exact", "cpi", "TabularMDP", "random_mdp", "LQRProblem"]
