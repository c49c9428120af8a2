"""The compiled core: every per-step algorithm, written once as numba kernels over arrays.

* :mod:`~torchrl_stereonav.core.rng`: counter-based random streams (seed, stream, counter).
* :mod:`~torchrl_stereonav.core.physics`: motion, projection (eqs. 2-8), catch test, starts.
* :mod:`~torchrl_stereonav.core.statemap`: map lookup, experience lists, split triggers, the cut.
* :mod:`~torchrl_stereonav.core.tabular`: the paper's action rule, Watkins Q(lambda).
* :mod:`~torchrl_stereonav.core.loop`: the fused training loop and the greedy tests.

The TorchRL classes (:class:`~torchrl_stereonav.envs.StereoNavEnv`,
:class:`~torchrl_stereonav.transforms.HybridStateQuantizer`,
:class:`~torchrl_stereonav.tabular.TabularQ`, :class:`~torchrl_stereonav.tabular.PaperExploration`,
:class:`~torchrl_stereonav.tabular.WatkinsQLambda`, :class:`~torchrl_stereonav.statemap.SplitTrigger`)
are their adapters: they hand NumPy views of their tensors to the kernels. Users never call
kernels directly. The kernels run on the CPU and are cached on disk (numba's ``cache=True``),
so a second process pays no compile.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["as_array"]


def as_array(value: torch.Tensor, dtype, *shape: int) -> np.ndarray:
    """A tensor's values as the C-contiguous NumPy array of ``dtype`` a kernel takes:
    flat, or reshaped to ``shape`` (a view of a contiguous CPU tensor of that dtype,
    otherwise a copy). NumPy's reshape and cast cost a fraction of torch's per call,
    which the adapters pay several times a step.

    Examples:
        >>> as_array(torch.tensor([[1, 2], [3, 4]]), np.float64).tolist()
        [1.0, 2.0, 3.0, 4.0]
        >>> as_array(torch.ones(2, 3, dtype=torch.bool), np.bool_, -1, 3).shape
        (2, 3)
    """
    array = value.detach().cpu().numpy()
    return np.ascontiguousarray(array.reshape(shape or (-1,)), dtype=dtype)
