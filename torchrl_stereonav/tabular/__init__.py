"""Tabular learning: the Q table, the paper's exploration rule, Watkins' Q(lambda), splitting."""

from torchrl_stereonav.tabular.exploration import PaperExploration
from torchrl_stereonav.tabular.q_table import TabularQ
from torchrl_stereonav.tabular.qlambda import WatkinsQLambda
from torchrl_stereonav.tabular.splitting import SplitTrigger

__all__ = ["PaperExploration", "SplitTrigger", "TabularQ", "WatkinsQLambda"]
