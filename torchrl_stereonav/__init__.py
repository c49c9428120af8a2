"""TorchRL components for vision-based navigation learning with a hybrid state map.

Reproduces "Vision-based Reinforcement Learning for Robot Navigation" (stereo
pseudo-disparity states, hybrid static/splitting state map, Watkins' Q(lambda))
as modular TorchRL parts.
"""

import gc as _gc

# torch, tensordict and torchrl make millions of objects while they import. The cyclic
# collector would walk them again and again meanwhile, and then at every later full
# collection (about 1 s of a 5-s import on a 2-core CPU, and 0.4 s more of a recipe's
# process, measured). So it pauses while this package's imports run, and the objects that
# exist then (modules, classes and functions that live as long as the process) are moved
# to the permanent generation (``gc.freeze()``; ``gc.unfreeze()`` undoes it). The
# collector is then restored as it was, also on an import error.
_collecting = _gc.isenabled()
_gc.disable()
try:
    from torchrl_stereonav import geometry
    from torchrl_stereonav.envs import ACTION_NAMES, StereoNavConfig, StereoNavEnv

    _gc.freeze()
finally:
    if _collecting:
        _gc.enable()
del _collecting

__version__ = "0.1.0"

__all__ = ["ACTION_NAMES", "StereoNavConfig", "StereoNavEnv", "geometry", "__version__"]
