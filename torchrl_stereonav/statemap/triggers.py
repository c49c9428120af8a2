"""When to split (section 2.3): experience lists, ambiguous states and action loops."""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_stereonav.config import PAPER
from torchrl_stereonav.core import as_array
from torchrl_stereonav.core import statemap as kernels
from torchrl_stereonav.core.arrays import LearnerArrays, TableArrays, TriggerArrays
from torchrl_stereonav.core.loop import split_and_follow
from torchrl_stereonav.statemap.map import HybridStateMap
from torchrl_stereonav.statemap.protocol import SplitFollower, SplitResult

__all__ = ["SplitTrigger", "alternating_turns"]

_COUNTERS = kernels.COUNTER_NAMES  # per run
_log = logging.getLogger(__name__)


def alternating_turns(actions: torch.Tensor) -> torch.Tensor:
    """Bool ``[...]``: the actions along the last dimension alternate turn left / turn
    right (``L R L R ..`` or ``R L R L ..``), the paper's action loop
    (:func:`torchrl_stereonav.core.statemap.alternating`).

    Examples:
        >>> alternating_turns(torch.tensor([[0, 1, 0, 1], [1, 0, 1, 0], [0, 1, 1, 0], [0, 1, 0, 2]])).tolist()
        [True, True, False, False]
    """
    flat = as_array(actions, np.int64, -1, actions.shape[-1])
    return torch.from_numpy(kernels.alternating_rows(flat)).reshape(actions.shape[:-1])


class SplitTrigger:
    """Feeds the experience lists and splits cells when the paper says so.

    For every transition, the physical state where the action was taken goes
    into the fail list of (cell, action) when the instant reward was negative,
    else into the succeed list (:meth:`HybridStateMap.record`). A cell is then
    split when

    * it is *ambiguous*: all its Q values are negative (the exploration module
      flags this as ``"ambiguous"`` when choosing the action), or
    * the robot is caught in an *action loop*: its last ``loop_window`` actions
      alternate turn-left / turn-right (``L R L R`` or ``R L R L`` for the
      default window of 4), i.e. it swings back and forth over the same view
      instead of acting. The loop's cell is the one of the state the last
      action was taken in; the robot's history restarts after a trigger and at
      every episode end.

    The ``followers`` follow every split: the Q table and the learner inside the split's
    kernel (:meth:`split`), anything else that keeps per-cell state through
    :class:`~torchrl_stereonav.statemap.SplitFollower`. A map at its capacity
    stops splitting: the refused splits are counted per run (``refused``) and
    logged once per run through :mod:`logging`; learning goes on.

    Transitions are ``[B]`` / ``[]`` for a map without runs, ``[R, B]`` for a map
    of R runs; each run's loop history, counters and splits are its own.

    Args:
        state_map: the map (a :class:`HybridStateMap`, or a quantizer holding one as ``.map``).
        followers: follow every split: objects with ``follow_arrays()`` (:class:`~torchrl_stereonav.tabular.TabularQ`,
            :class:`~torchrl_stereonav.tabular.WatkinsQLambda`) or ``follow_split(results)``.

    Keyword Args:
        loop_window: length of the alternating turn pattern that counts as a loop
            (>= 2); ``None`` disables loop triggers.
        split_ambiguous: ambiguous states trigger splits.
        split: split at all. False keeps the static map (triggers are still counted).
        split_visits: a baseline, not the paper (None, the default: the paper's
            triggers): count-based adaptive splitting as in AdaQL. A cell is halved
            across its longer side (:meth:`HybridStateMap.split` with ``halve``) once
            the robots of its run have taken this many steps from it; the halves
            start counting from 0. The paper's triggers are still counted, but only
            the counts split.

    Examples:
        >>> from tensordict import TensorDict
        >>> cells = HybridStateMap(10, 7)
        >>> trigger = SplitTrigger(cells, loop_window=4)
        >>> def step(action, x):  # one robot at cell 9 (x_left 32..63, d' 2..3)
        ...     return TensorDict({"physical_state": torch.tensor([[x, 3]]), "state_index": torch.tensor([9]),
        ...                        "action": torch.tensor([action]), "ambiguous": torch.tensor([False]),
        ...                        "next": {"reward": torch.tensor([[-1000.0 if x >= 40 else 0.0]]),
        ...                                 "done": torch.tensor([[False]])}}, [1])
        >>> [trigger.observe(step(a, x)).tolist() for a, x in ((0, 32), (1, 32), (0, 45), (1, 45))]
        [[], [], [], [[0, 9]]]
        >>> [len(r.children) for r in trigger.split(torch.tensor([[0, 9]]))], cells.num_cells
        ([2], 71)
    """

    def __init__(
        self,
        state_map: HybridStateMap,
        followers: Sequence[SplitFollower] = (),
        *,
        loop_window: int | None = PAPER.loop_window,
        split_ambiguous: bool = True,
        split: bool = True,
        split_visits: int | None = None,
    ) -> None:
        state_map = getattr(state_map, "map", state_map)
        if not isinstance(state_map, HybridStateMap):
            raise TypeError(f"state_map must be a HybridStateMap (or a quantizer), got {type(state_map).__name__}")
        if loop_window is not None and (isinstance(loop_window, bool) or not isinstance(loop_window, int)
                                        or loop_window < 2):  # fmt: skip
            raise ValueError(f"loop_window must be an int >= 2 or None, got {loop_window!r}")
        for name, value in (("split_ambiguous", split_ambiguous), ("split", split)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}")
        if split_visits is not None and (isinstance(split_visits, bool) or not isinstance(split_visits, int)
                                         or split_visits < 1):  # fmt: skip
            raise ValueError(f"split_visits must be an int >= 1 or None, got {split_visits!r}")
        for follower in followers:
            if not (hasattr(follower, "follow_arrays") or isinstance(follower, SplitFollower)):
                raise TypeError(f"followers must have follow_arrays() (the table, the learner) or follow_split(results), "
                                f"got {type(follower).__name__}")  # fmt: skip
        self.map, self.followers = state_map, list(followers)
        self.loop_window, self.split_ambiguous, self.split_enabled = loop_window, split_ambiguous, split
        self.split_visits = split_visits
        # The kernels' ``cuts`` (core.statemap.split_cell): None for a count-based run, which only
        # halves, so that its kernels compile without the list cuts; True otherwise.
        self.cuts = None if split_visits is not None else True
        runs = state_map.num_runs
        # Steps taken from each (run, cell) since the cell was made (split_visits only).
        self.visits = torch.zeros(runs, state_map.max_cells, dtype=torch.int64) if split_visits is not None else None
        self.history: torch.Tensor | None = None  # [N, loop_window] last actions, -1 = none
        # Per run: splits that created cells, ambiguous and loop triggers, splits refused at
        # capacity (the columns of ``counters``, also as named views).
        self.counters = torch.zeros(runs, len(_COUNTERS), dtype=torch.int64)
        self._no_visits = torch.zeros(runs, 1, dtype=torch.int64)  # what the kernels get without split_visits
        self._no_history = torch.full((0, 1), -1, dtype=torch.int64)  # before the first step: no robots yet
        options = np.zeros(4, dtype=np.int64)
        options[kernels.SPLIT_AMBIGUOUS], options[kernels.LOOP_WINDOW] = split_ambiguous, loop_window or 0
        options[kernels.SPLIT_VISITS], options[kernels.SPLIT_ENABLED] = split_visits or 0, split
        self._options = options
        self._scratch: np.ndarray | None = None  # split_and_follow's table where no table follows

    splits = property(lambda self: self.counters[:, 0], doc="Splits that created cells, per run.")
    ambiguous_triggers = property(lambda self: self.counters[:, 1], doc="Ambiguous-state triggers, per run.")
    loop_triggers = property(lambda self: self.counters[:, 2], doc="Action-loop triggers, per run.")
    refused = property(lambda self: self.counters[:, 3], doc="Splits refused at the map's capacity, per run.")

    def warn_full(self, refused_before: torch.Tensor) -> None:
        """Logs, once per run, that its map is full: for the runs whose ``refused`` count
        has left 0 since ``refused_before`` (a copy taken before some splits)."""
        for run in ((self.refused > 0) & (refused_before == 0)).nonzero().flatten().tolist():
            _log.warning("run %d: the map is full (max_cells=%d), splits are refused from now on", run,
                         self.map.max_cells)  # fmt: skip

    def ensure_rows(self, rows: int) -> None:
        """Makes the loop windows of ``rows`` robots (they restart on a change of the robot count)."""
        if self.history is None or self.history.shape[0] != rows:
            self.history = torch.full((rows, self.loop_window or 1), -1, dtype=torch.int64)

    def arrays(self) -> TriggerArrays:
        """The kernels' :class:`~torchrl_stereonav.core.arrays.TriggerArrays` (:meth:`ensure_rows` first)."""
        visits = self.visits if self.visits is not None else self._no_visits
        history = self.history if self.history is not None else self._no_history
        return TriggerArrays(history.numpy(), visits.numpy(), self.counters.numpy(), self._options)

    def observe(self, transition: TensorDictBase, active: torch.Tensor | None = None) -> torch.Tensor:
        """Records one step; returns the ``(run, cell)`` pairs to split, ``[K, 2]`` int64, sorted.

        ``active`` (bool, the transition's batch shape) leaves the other rows out
        entirely (runs that stand still).
        """
        physical = transition.get("physical_state")
        rows = physical.shape[:-1].numel()
        self.ensure_rows(rows)
        ambiguous = transition.get("ambiguous", None) if self.split_ambiguous else None
        keys = np.empty(rows, dtype=np.int64)
        reward = as_array(transition.get(("next", "reward")), np.float64, rows)
        count = kernels.observe_rows(
            self.map.arrays(), self.arrays(), rows // self.map.num_runs,
            as_array(physical, np.int64, rows, 2), as_array(transition.get("state_index"), np.int64),
            as_array(transition.get("action"), np.int64), reward < 0,
            as_array(transition.get(("next", "done")), np.bool_),
            np.zeros(rows, dtype=np.bool_) if ambiguous is None else as_array(ambiguous, np.bool_),
            np.ones(rows, dtype=np.bool_) if active is None else as_array(active, np.bool_), keys,
        )  # fmt: skip
        keys = keys[:count]
        return torch.from_numpy(np.stack((keys // self.map.max_cells, keys % self.map.max_cells), axis=-1))

    def split(self, pairs: torch.Tensor) -> list[SplitResult]:
        """Splits each ``(run, cell)`` of ``pairs``, the followers following.

        Each pair goes through :func:`~torchrl_stereonav.core.loop.split_and_follow`, the
        fused loop's kernel, with the arrays of the followers that have ``follow_arrays()``
        (the table's values and forgiveness flags, the learner's traces); the other
        followers get :meth:`~torchrl_stereonav.statemap.SplitFollower.follow_split` of the
        results. Returns the results of the splits that created cells.
        """
        table, learner = self._follow_arrays()
        robots = learner.trace_length.shape[0] // self.map.num_runs
        results = []
        grid, trigger = self.map.arrays(), self.arrays()
        children = np.empty(self.map.max_cells, dtype=np.int64)
        clean = np.empty((self.map.max_cells, self.map.num_actions), dtype=np.bool_)
        untried = np.empty_like(clean)
        refused = self.refused.clone()
        for run, cell in pairs.tolist():  # (a cell with nothing to cut comes back whole)
            parts = split_and_follow(grid, table, learner, trigger, robots, run, cell, self.cuts, children, clean,
                                     untried)  # fmt: skip
            if parts > 1:
                results.append(self.map.result(run, cell, children[:parts], clean[:parts]))
        self.warn_full(refused)
        if results:
            for follower in self.followers:
                if not hasattr(follower, "follow_arrays"):
                    follower.follow_split(results)
        return results

    def _follow_arrays(self) -> tuple[TableArrays, LearnerArrays]:
        """The split kernel's table and learner: the followers' ``follow_arrays()``, or
        stand-ins that follow nothing (a scratch table, no traces)."""
        table = learner = None
        for follower in self.followers:
            given = follower.follow_arrays() if hasattr(follower, "follow_arrays") else None
            if isinstance(given, TableArrays):
                table = given
            elif isinstance(given, LearnerArrays):
                learner = given
        if table is None:  # no table follows: its rows go to a scratch table of the map's shape
            if self._scratch is None:
                self._scratch = np.zeros((self.map.num_runs, self.map.max_cells, self.map.num_actions))
            table = TableArrays(self._scratch.reshape(-1), self._scratch, False, False)
        if learner is None:
            learner = LearnerArrays(np.zeros(0), np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1)),
                                    np.zeros(0, dtype=np.int64), np.zeros(3), np.zeros(4, dtype=np.int64))  # fmt: skip
        return table, learner

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Loop windows and counters (tensors only)."""
        state = {name: self.counters[:, k].clone() for k, name in enumerate(_COUNTERS)}
        state.update(history=None if self.history is None else self.history.clone(),
                     visits=None if self.visits is None else self.visits.clone())  # fmt: skip
        return state

    @staticmethod
    def select_run_state(state: dict, run: int, runs: int, robots: int) -> dict:
        """Run ``run``'s part of a :meth:`state_dict` of ``runs`` runs of ``robots`` robots:
        its counters and visit counts, and its robots' loop windows."""
        rows = slice(run * robots, (run + 1) * robots)

        def part(key, value):
            if value is None:
                return None
            if key == "history":  # per robot
                return value[rows].clone()
            return value[run : run + 1].clone() if value.dim() and value.shape[0] == runs else value

        return {key: part(key, value) for key, value in state.items()}

    @staticmethod
    def concat_run_states(states: list[dict], runs: list[int], robots: int) -> dict:
        """The inverse of :meth:`select_run_state`: the runs of ``states`` one after another
        (state ``i`` of ``runs[i]`` runs). A run whose loop windows have not started yet gets
        the windows its first step starts (no action, no state)."""
        unfilled = {"history": -1}
        joined = {}
        for key in states[0]:
            parts = [s[key] for s in states]
            started = [p for p in parts if p is not None]
            if started and len(started) < len(parts):
                if key not in unfilled:
                    raise ValueError(f"states differ in whether trigger {key!r} has started")
                parts = [torch.full((r * robots, *started[0].shape[1:]), unfilled[key], dtype=started[0].dtype)
                         if p is None else p for p, r in zip(parts, runs)]  # fmt: skip
            joined[key] = None if not started else torch.cat(parts)
        return joined

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict` (after validating every entry)."""
        runs = self.map.num_runs
        for name in _COUNTERS:
            value = state.get(name)
            if not (isinstance(value, torch.Tensor) and value.dtype == torch.int64 and value.shape == (runs,)
                    and bool((value >= 0).all())):  # fmt: skip
                raise ValueError(f"SplitTrigger state {name!r} must be an int64 tensor [{runs}] >= 0")
        window = self.loop_window or 1
        history = state.get("history")
        if history is not None and not (
            isinstance(history, torch.Tensor) and history.dtype == torch.int64 and history.dim() == 2
            and history.shape[1] == window
        ):  # fmt: skip
            raise ValueError(f"SplitTrigger state 'history' must be None or int64 [N, {window}]")
        visits = state.get("visits")
        if (visits is None) != (self.visits is None) or visits is not None and not (
            isinstance(visits, torch.Tensor) and visits.dtype == torch.int64 and visits.shape == self.visits.shape
            and bool((visits >= 0).all())
        ):  # fmt: skip
            raise ValueError(f"SplitTrigger state 'visits' must be {'None' if self.visits is None else 'an int64 tensor '}"
                             f"{'' if self.visits is None else list(self.visits.shape)} (split_visits="
                             f"{self.split_visits})")  # fmt: skip
        if visits is not None:
            self.visits = visits.clone()
        self.history = None if history is None else history.clone()
        for k, name in enumerate(_COUNTERS):
            self.counters[:, k] = state[name]
