"""Tabular learning: the Q table, the paper's exploration rule, Watkins' Q(lambda).

Splitting lives with the map, in :mod:`torchrl_stereonav.statemap`.
"""

from torchrl_stereonav.tabular.agent import TabularAgent
from torchrl_stereonav.tabular.exploration import PaperExploration
from torchrl_stereonav.tabular.loss import QLambdaLoss, collector_policy
from torchrl_stereonav.tabular.q_table import TabularQ
from torchrl_stereonav.tabular.qlambda import NonFiniteValueError, WatkinsQLambda

__all__ = ["NonFiniteValueError", "PaperExploration", "QLambdaLoss", "TabularAgent", "TabularQ", "WatkinsQLambda", "collector_policy"]
