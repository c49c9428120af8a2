"""Counter-based random numbers: a run's draws are a function of (seed, stream, counter).

Every random number of the package comes from :func:`uniform`, a SplitMix64 hash of a
stream key and a counter (Steele, Lea and Flood 2014, "Fast splittable pseudorandom
number generators": SplitMix64's output is ``mix64(seed + n * golden)``, i.e. already
counter-based). A run keeps one ``key`` per purpose (starts, exploration, greedy tests)
and one ``counter`` it advances by one per number. Nothing else decides a draw, so no
batch size, chunk size, robot of another run or code path (fused loop, TorchRL
pipeline, a resumed checkpoint) can change a run's numbers.

Keys come from NumPy's ``SeedSequence`` over ``(seed, stream)`` (:func:`stream_key`),
which decorrelates neighbouring seeds and streams.
"""

from __future__ import annotations

import numba
import numpy as np

from torchrl_stereonav.core import lock_caches

__all__ = ["EXPLORATION_STREAM", "REPLAY_STREAM", "START_PROBE_STREAM", "START_STREAM", "TEST_STREAM", "stream_key", "stream_keys", "uniform",
           "uniforms"]

START_STREAM = 0
"""Stream of a run's start poses and random targets (the env)."""
EXPLORATION_STREAM = 1
"""Stream of a run's exploration draws (the paper's rule)."""
TEST_STREAM = 2
"""Stream of a run's greedy-test tie-breaks."""
REPLAY_STREAM = 3
"""Stream of a run's replay-buffer sample indices (the neural learners)."""
START_PROBE_STREAM = 5
"""Stream of the env's check, at construction, that its config's starts are not too rare."""

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_ONE = np.uint64(1)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2 ** -53


def stream_key(seed: int, stream: int) -> int:
    """The 64-bit key of ``stream`` for a run seeded ``seed`` (both ints >= 0).

    Examples:
        >>> stream_key(0, 1) == stream_key(0, 1) != stream_key(1, 1)
        True
    """
    for name, value in (("seed", seed), ("stream", stream)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    return int(np.random.SeedSequence([int(seed), int(stream)]).generate_state(1, dtype=np.uint64)[0])


def stream_keys(seeds, stream: int) -> np.ndarray:
    """``uint64 [len(seeds)]`` keys of one stream, one per run."""
    return np.array([stream_key(s, stream) for s in seeds], dtype=np.uint64)


@numba.njit(cache=True, _nrt=False)
def _mix64(z):
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@numba.njit(cache=True, _nrt=False)
def uniform(key, counter):
    """The number at ``counter`` of the stream ``key``: a float64 in ``[0, 1)`` (53 bits).

    ``key`` is a uint64, ``counter`` an int64 >= 0.
    """
    z = _mix64(key + (np.uint64(counter) + _ONE) * _GOLDEN)
    return np.float64(z >> _S11) * _TO_UNIT


@numba.njit(cache=True)
def uniforms(keys, counters, count):
    """``float64 [len(keys), count]``: the next ``count`` numbers of each run's stream
    (row ``r`` from ``keys[r]`` at ``counters[r]``, ``counters[r] + 1``, ...); advances
    ``counters`` by ``count`` in place. A run's numbers depend on its key and counter alone,
    so a run drawn inside a batch of runs gets what it gets alone."""
    out = np.empty((keys.shape[0], count), dtype=np.float64)
    for r in range(keys.shape[0]):
        start = counters[r]
        for i in range(count):
            out[r, i] = uniform(keys[r], start + i)
        counters[r] = start + count
    return out


lock_caches(globals())  # this module's kernels' cache files, under a lock (see core/__init__.py)
