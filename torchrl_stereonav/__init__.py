"""TorchRL components for vision-based navigation learning with a hybrid state map.

Reproduces "Vision-based Reinforcement Learning for Robot Navigation" (stereo
pseudo-disparity states, hybrid static/splitting state map, Watkins' Q(lambda))
as modular TorchRL parts.
"""

import gc as _gc

# torch, tensordict and torchrl make millions of objects while they import, and the
# cyclic collector walks them again and again meanwhile (about 1 s of the 5 s import on
# a 2-core CPU, measured); it pauses while this package's imports run, and is restored
# after (as it was, also on an import error).
_collecting = _gc.isenabled()
_gc.disable()
try:
    from torchrl_stereonav import geometry
    from torchrl_stereonav.envs import ACTION_NAMES, StereoNavConfig, StereoNavEnv
finally:
    if _collecting:
        _gc.enable()
del _collecting

__version__ = "0.1.0"

__all__ = ["ACTION_NAMES", "StereoNavConfig", "StereoNavEnv", "geometry", "__version__"]
