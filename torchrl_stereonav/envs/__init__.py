"""Environments: the paper's stereo navigation simulator and its renderer."""

from torchrl_stereonav.envs.render import StereoRenderer
from torchrl_stereonav.envs.stereo_nav import ACTION_NAMES, StereoNavConfig, StereoNavEnv, scale_physical_state

__all__ = ["ACTION_NAMES", "StereoNavConfig", "StereoNavEnv", "StereoRenderer", "scale_physical_state"]
