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
``loop._train_chunk`` would keep the old version of a ``statemap`` kernel it calls after
that file changed (a wrong result, no error: the fused loop and the step-by-step
pipeline would disagree). Kernels of this package are therefore
cached under the stamp of all its kernel files together (:func:`core_stamp`): any change
to any of them recompiles them all, in a source checkout, after an upgrade, and under
``NUMBA_CACHE_DIR`` alike.

numba's cache files are not safe for processes that compile at the same time (numba issue
#10128): saving reads the function's index, adds an entry and writes it back, unlocked, so two
processes compiling two variants of one kernel (the pytest-xdist workers, a sweep's pool)
can leave an index entry that names the other variant's data file, and a later process
would run the wrong variant for its arguments. Every kernel of this package therefore reads
and writes its cache files under a lock of its cache folder (:func:`lock_caches`; ``fcntl``,
so on POSIX systems: elsewhere the files are numba's own).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import warnings

import numpy as np
import torch
from numba.core import caching as _numba_caching

__all__ = ["as_array", "core_stamp", "lock_caches"]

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

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX (Windows): numba's own, unlocked files
    fcntl = None

LOCK_NAME = "torchrl_stereonav.lock"  # in each cache folder


@contextlib.contextmanager
def _cache_lock(folder: str, exclusive: bool):
    """An ``flock`` of ``folder``'s :data:`LOCK_NAME`: exclusive to write, shared to read.
    Without ``fcntl``, where the lock file cannot be opened (a read-only folder, which
    nobody writes; a folder not made yet) or where the file system refuses locks, no lock."""
    handle = None
    if fcntl is not None:
        try:
            handle = os.open(os.path.join(folder, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
            fcntl.flock(handle, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        except OSError:
            if handle is not None:
                os.close(handle)
            handle = None
    try:
        yield
    finally:
        if handle is not None:
            os.close(handle)  # (closing releases the lock)


try:
    _IndexDataCacheFile = _numba_class("IndexDataCacheFile")
except AttributeError:  # pragma: no cover - a numba without it: lock_caches then locks nothing
    warnings.warn("torchrl_stereonav: unknown numba cache internals; the kernels' cache files are not locked, so "
                  "processes that compile at the same time may leave a wrong cache entry", RuntimeWarning,
                  stacklevel=2)  # fmt: skip
    _IndexDataCacheFile = object


class _LockedIndexDataCacheFile(_IndexDataCacheFile):
    """numba's index and data files of one kernel, saved under an exclusive lock of their
    folder and loaded under a shared one: a save's read-modify-write of the index and its
    data file are one step to any other process, and a load never sees an index entry
    before its data."""

    def __init__(self, plain) -> None:  # noqa: D107 - takes over a plain cache file's settings
        self.__dict__.update(plain.__dict__)

    def save(self, key, data):
        os.makedirs(self._cache_path, exist_ok=True)
        with _cache_lock(self._cache_path, exclusive=True):
            super().save(key, data)

    def load(self, key):
        with _cache_lock(self._cache_path, exclusive=False):
            return super().load(key)


def lock_caches(namespace: dict) -> None:
    """Puts every cached kernel (numba dispatcher) of a module's ``namespace`` on
    :class:`_LockedIndexDataCacheFile`; each ``core`` module calls it on its ``globals()``
    after its kernels. Kernels of other modules and packages are left as they are."""
    if _IndexDataCacheFile is object:  # pragma: no cover - see above
        return
    for value in namespace.values():
        cache = getattr(value, "_cache", None)
        plain = getattr(cache, "_cache_file", None)
        if plain is not None and not isinstance(plain, _LockedIndexDataCacheFile) and \
                os.path.dirname(os.path.abspath(value.py_func.__code__.co_filename)) == _CORE_DIR:  # fmt: skip
            cache._cache_file = _LockedIndexDataCacheFile(plain)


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
