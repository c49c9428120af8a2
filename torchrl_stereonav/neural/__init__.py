"""Networks as first-class learners: float observations, seeds stacked as one program."""

from torchrl_stereonav.neural.dqn import DQNConfig, DQNTrainer, StackedDQN
from torchrl_stereonav.neural.observation import FloatObservation
from torchrl_stereonav.neural.ppo import PPOConfig, PPOTrainer
from torchrl_stereonav.neural.qlambda import QLambdaConfig, QLambdaTrainer
from torchrl_stereonav.neural.stacked import StackedMLP, StackedQValue
from torchrl_stereonav.neural.trainer import StackedTrainer

__all__ = ["DQNConfig", "DQNTrainer", "FloatObservation", "PPOConfig", "PPOTrainer", "QLambdaConfig", "QLambdaTrainer", "StackedDQN", "StackedMLP",
           "StackedQValue", "StackedTrainer"]
