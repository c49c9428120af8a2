"""TorchRL components for vision-based navigation learning with a hybrid state map.

Reproduces "Vision-based Reinforcement Learning for Robot Navigation" (stereo
pseudo-disparity states, hybrid static/splitting state map, Watkins' Q(lambda))
as modular TorchRL parts.
"""

from torchrl_stereonav import geometry
from torchrl_stereonav.envs import ACTION_NAMES, StereoNavConfig, StereoNavEnv

__version__ = "0.1.0"

__all__ = ["ACTION_NAMES", "StereoNavConfig", "StereoNavEnv", "geometry", "__version__"]
