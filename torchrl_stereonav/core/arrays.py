"""The kernels' state by name: one named tuple of NumPy arrays per component.

Each adapter's ``arrays()`` returns its tuple (views of its tensors: the kernels write
through them), and the kernels take the tuples whole, reading fields by name
(``grid.table``, ``learner.trace_length``), so no call site hands arrays over in an
order that two arrays of one type could swap unnoticed. numba compiles a named tuple
as a struct of its fields; the tuples cost nothing per call.

* :class:`EnvArrays` (:meth:`StereoNavEnv.arrays <torchrl_stereonav.envs.StereoNavEnv.arrays>`)
* :class:`MapArrays` (:meth:`HybridStateMap.arrays <torchrl_stereonav.statemap.HybridStateMap.arrays>`)
* :class:`TableArrays` (:meth:`TabularQ.arrays <torchrl_stereonav.tabular.TabularQ.arrays>`)
* :class:`ExploreArrays` (:meth:`PaperExploration.arrays <torchrl_stereonav.tabular.PaperExploration.arrays>`)
* :class:`LearnerArrays` (:meth:`WatkinsQLambda.arrays <torchrl_stereonav.tabular.WatkinsQLambda.arrays>`)
* :class:`TriggerArrays` (:meth:`SplitTrigger.arrays <torchrl_stereonav.statemap.SplitTrigger.arrays>`)
* :class:`Pending`, :class:`Progress` and :class:`Buffers`: the fused loop's own
  (:class:`~torchrl_stereonav.training.OnlineTrainer`).
"""

from __future__ import annotations

from collections import namedtuple

__all__ = ["Buffers", "EnvArrays", "ExploreArrays", "LearnerArrays", "MapArrays", "Pending", "Progress", "TableArrays",
           "TriggerArrays"]  # fmt: skip

EnvArrays = namedtuple("EnvArrays", ["params", "motion", "pose", "target", "start", "steps", "keys", "counters"])
EnvArrays.__doc__ = """The simulation of B robots: ``params`` (the task, :func:`~torchrl_stereonav.core.physics.task_params`),
``motion`` (per action: turn, distance), ``pose`` ``[B, 5]``, ``target`` ``[B, 2]``, ``start`` (the
start draws' settings), ``steps`` ``[B]`` (steps in the episode), ``keys`` / ``counters`` ``[R]``
(each run's start stream)."""

MapArrays = namedtuple("MapArrays", ["table", "boxes", "parents", "cells", "fail", "succeed", "counts", "d_low"])
MapArrays.__doc__ = """R maps: the lookup ``table`` ``[R, X, D]`` (cell of each grid point), ``boxes``
``[R, C, 4]``, ``parents`` ``[R, C]``, ``cells`` ``[R]`` (cells in use), the experience lists ``fail``
/ ``succeed`` ``[R, A, X, D]``, their ``counts`` ``[R, C, A, 2]``, and ``d_low`` (the grid's lowest d')."""

TableArrays = namedtuple("TableArrays", ["flat", "values", "forgive_clean", "forgive_untried"])
TableArrays.__doc__ = """The Q table: ``values`` ``[R, C, A]`` and ``flat``, the same memory as one row
per (run, cell) and action; how a split's new cells inherit (``forgive_clean``, ``forgive_untried``)."""

ExploreArrays = namedtuple("ExploreArrays", ["keys", "counters", "greedy_prob"])
ExploreArrays.__doc__ = """The paper's action rule: each run's exploration stream (``keys``, ``counters``
``[R]``) and the probability of the greedy action."""

LearnerArrays = namedtuple("LearnerArrays", ["visits", "trace_index", "trace_value", "trace_length", "settings",
                                             "options"])  # fmt: skip
LearnerArrays.__doc__ = """Watkins Q(lambda): per-pair update counts ``visits`` (``alpha_visits``; empty
without), each robot's sparse trace (``trace_index`` / ``trace_value`` ``[B, capacity]``,
``trace_length`` ``[B]``), and the float ``settings`` and int ``options`` vectors, indexed by the
constants of :mod:`torchrl_stereonav.core.tabular`."""

TriggerArrays = namedtuple("TriggerArrays", ["history", "visits", "counters", "options"])
TriggerArrays.__doc__ = """The split trigger: each robot's loop window ``history`` ``[B, window]``, the
steps taken from each cell ``visits`` ``[R, C]`` (``split_visits``), the per-run ``counters``
(:data:`~torchrl_stereonav.core.statemap.COUNTER_NAMES`) and ``options``, indexed by the constants
of :mod:`torchrl_stereonav.core.statemap`."""

Pending = namedtuple("Pending", ["physical", "cell", "action", "ambiguous", "lost", "values"])
Pending.__doc__ = """The step each robot is about to take: where it is (``physical`` ``[B, 2]``, its
``cell``), the ``action`` chosen there, whether the state was ``ambiguous``, whether the last step
lost the target, and the action ``values`` it was chosen from ``[B, A]``."""

Progress = namedtuple("Progress", ["episode_steps", "episode_return", "episode_lost", "frames", "episodes", "goal"])
Progress.__doc__ = """Episode bookkeeping: each robot's steps, return and lost steps in its episode
``[B]``, each run's ``frames`` and ``episodes`` ``[R]``, and the ``goal`` each run works towards."""

Buffers = namedtuple("Buffers", ["records", "transitions"])
Buffers.__doc__ = """Where the fused loop writes: one row per finished episode to ``records``
(:data:`~torchrl_stereonav.core.loop.RECORD_FIELDS`), one per transition to ``transitions``
(:data:`~torchrl_stereonav.core.loop.TRANSITION_FIELDS`; no rows: none)."""
