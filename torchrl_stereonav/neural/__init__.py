"""Networks as first-class learners: float observations, seeds stacked as one program."""

from torchrl_stereonav.neural.dqn import DQNConfig, DQNTrainer, StackedDQN
from torchrl_stereonav.neural.observation import FloatObservation
from torchrl_stereonav.neural.stacked import StackedMLP, StackedQValue

__all__ = ["DQNConfig", "DQNTrainer", "FloatObservation", "StackedDQN", "StackedMLP", "StackedQValue"]
