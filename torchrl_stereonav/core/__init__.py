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

numba's cache stamps each function with its own file only, so a cached
``loop.train_chunk`` kept the old version of a ``statemap`` kernel it calls after that
file changed (a wrong result, no error: found on 2026-12-21 when the fused loop and the
step-by-step pipeline disagreed after an edit). Kernels of this package are therefore
cached under the stamp of all its kernel files together (:func:`core_stamp`): any change
to any of them recompiles them all, in a source checkout, after an upgrade, and under
``NUMBA_CACHE_DIR`` alike.
"""

from __future__ import annotations

import hashlib
import os
import warnings

import numpy as np
import torch
from numba.core import caching as _numba_caching

__all__ = ["as_array", "core_stamp"]

_CORE_DIR = os.path.dirname(os.path.abspath(__file__))


def core_stamp(directory: str = _CORE_DIR) -> str:
    """The SHA-256 of every ``.py`` file of ``directory`` (names and contents, in name
    order): the cache stamp of the kernels defined there."""
    digest = hashlib.sha256()
    for name in sorted(os.listdir(directory)):
        if name.endswith(".py"):
            with open(os.path.join(directory, name), "rb") as source:
                digest.update(name.encode() + b"\0" + source.read() + b"\0")
    return digest.hexdigest()


_STAMP = core_stamp()


class _WholeCoreStamp:
    """A numba cache locator for this directory's kernels, stamped with :func:`core_stamp`."""

    @classmethod
    def from_function(cls, py_func, py_file):
        if os.path.dirname(os.path.abspath(py_file)) != _CORE_DIR:
            return None  # someone else's function: numba's own locators
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):
        return _STAMP


def _numba_class(name: str):
    """numba's caching class ``name`` (public since numba 0.61, ``_name`` before)."""
    return getattr(_numba_caching, name, None) or getattr(_numba_caching, "_" + name)


def _install_locators() -> None:
    try:
        locators = _numba_class("CacheImpl")._locator_classes
        bases = tuple(_numba_class(n) for n in ("UserProvidedCacheLocator", "InTreeCacheLocator",
                                                "UserWideCacheLocator"))  # fmt: skip
    except AttributeError:  # pragma: no cover - a numba without these internals
        warnings.warn("torchrl_stereonav: unknown numba cache internals; a cached kernel may keep an old version "
                      "of a kernel it calls after an upgrade (delete torchrl_stereonav/core/__pycache__ then)",
                      RuntimeWarning, stacklevel=2)  # fmt: skip
        return
    if not any(issubclass(c, _WholeCoreStamp) for c in locators):
        locators[:0] = [type(f"WholeCore{base.__name__}", (_WholeCoreStamp, base), {"__module__": __name__})
                        for base in bases]  # fmt: skip


_install_locators()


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
