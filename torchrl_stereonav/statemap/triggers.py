"""When to split (section 2.3): experience lists, ambiguous states and action loops."""

from __future__ import annotations

import logging
from typing import Sequence

import torch
from tensordict import TensorDictBase

from torchrl_stereonav.config import PAPER
from torchrl_stereonav.statemap.map import HybridStateMap
from torchrl_stereonav.statemap.protocol import MapFullError, SplitFollower, SplitResult

__all__ = ["SplitTrigger", "alternating_turns"]

TURN_LEFT, TURN_RIGHT = 0, 1
_COUNTERS = ("splits", "ambiguous_triggers", "loop_triggers", "mixed_triggers", "refused")  # per run
_log = logging.getLogger(__name__)


def _turn_patterns(window: int, device=None) -> torch.Tensor:
    """``[2, window]``: the two alternating turn sequences, L R L R .. and R L R L .."""
    pattern = torch.arange(window, device=device) % 2 * (TURN_RIGHT - TURN_LEFT) + TURN_LEFT
    return torch.stack((pattern, TURN_LEFT + TURN_RIGHT - pattern))


def alternating_turns(actions: torch.Tensor, patterns: torch.Tensor | None = None) -> torch.Tensor:
    """Bool ``[...]``: the actions along the last dimension alternate turn left / turn
    right (``L R L R ..`` or ``R L R L ..``), the paper's action loop.

    ``patterns`` (speed only): :func:`_turn_patterns` of the window, built once by a caller
    that asks every step.

    Examples:
        >>> alternating_turns(torch.tensor([[0, 1, 0, 1], [1, 0, 1, 0], [0, 1, 1, 0], [0, 1, 0, 2]])).tolist()
        [True, True, False, False]
    """
    if patterns is None:
        patterns = _turn_patterns(actions.shape[-1], actions.device)
    return (actions.unsqueeze(-2) == patterns).all(-1).any(-1)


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

    and, with ``split_mixed`` (an experiment, not the paper), when

    * an action *failed* (negative instant reward) in a cell where the same
      action also succeeded: the (cell, action)'s fail and succeed lists are
      both non-empty, the paper's ambiguity at the level of one action. The
      paper's ambiguous-state trigger waits until *every* action of the cell is
      negative, which, once lost steps no longer flow back along the traces
      (``lost_credit="pair"``), hardly happens (not once in 32 runs of the best
      preset, docs/reproduction.md): a cell where the 24-inch step
      overshoots at the near poses and not at the far ones then keeps that
      action's value low in the whole cell, and the robot creeps with short
      steps. The cut is the splitter's (:func:`~torchrl_stereonav.statemap.splitter.cut_box`),
      from the same lists; counted in ``mixed_triggers``.

    Every split is passed to the ``followers`` (the Q table, the learner: see
    :class:`~torchrl_stereonav.statemap.SplitFollower`). A map at its capacity
    stops splitting: the refused splits are counted per run (``refused``) and
    logged once per run through :mod:`logging`; learning goes on.

    Transitions are ``[B]`` / ``[]`` for a map without runs, ``[R, B]`` for a map
    of R runs; each run's loop history, counters and splits are its own.

    Args:
        state_map: the map (a :class:`HybridStateMap`, or a quantizer holding one as ``.map``).
        followers: told about every split, in order.

    Keyword Args:
        loop_window: length of the alternating turn pattern that counts as a loop
            (>= 2); ``None`` disables loop triggers.
        split_ambiguous: ambiguous states trigger splits.
        split: split at all. False keeps the static map (triggers are still counted).
        loop_as_failure: an experiment, off by default (not the paper): also enter
            the physical states and actions of a detected loop into the fail lists,
            so that a split can separate the states where the turns loop from those
            where the same turns make progress.
        split_visits: a baseline, not the paper (None, the default: the paper's
            triggers): count-based adaptive splitting as in AdaQL. A cell is halved
            across its longer side (:meth:`HybridStateMap.split` with ``halve``) once
            the robots of its run have taken this many steps from it; the halves
            start counting from 0. The paper's triggers are still counted, but only
            the counts split.
        split_mixed: an experiment, off by default (not the paper): a failed action
            whose (cell, action) also has succeed points triggers a split (see above).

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
        loop_as_failure: bool = False,
        split_visits: int | None = None,
        split_mixed: bool = False,
    ) -> None:
        state_map = getattr(state_map, "map", state_map)
        if not isinstance(state_map, HybridStateMap):
            raise TypeError(f"state_map must be a HybridStateMap (or a quantizer), got {type(state_map).__name__}")
        if loop_window is not None and (isinstance(loop_window, bool) or not isinstance(loop_window, int)
                                        or loop_window < 2):  # fmt: skip
            raise ValueError(f"loop_window must be an int >= 2 or None, got {loop_window!r}")
        for name, value in (("split_ambiguous", split_ambiguous), ("split", split),
                            ("loop_as_failure", loop_as_failure), ("split_mixed", split_mixed)):  # fmt: skip
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}")
        if split_visits is not None and (isinstance(split_visits, bool) or not isinstance(split_visits, int)
                                         or split_visits < 1):  # fmt: skip
            raise ValueError(f"split_visits must be an int >= 1 or None, got {split_visits!r}")
        for follower in followers:
            if not isinstance(follower, SplitFollower):
                raise TypeError(f"followers must have follow_split(results), got {type(follower).__name__}")
        self.map, self.followers = state_map, list(followers)
        self.loop_window, self.split_ambiguous, self.split_enabled = loop_window, split_ambiguous, split
        self.loop_as_failure, self.split_mixed = loop_as_failure, split_mixed
        self.split_visits = split_visits
        runs = state_map.num_runs
        # Steps taken from each (run, cell) since the cell was made (split_visits only).
        self.visits = None if split_visits is None else torch.zeros(
            runs, state_map.max_cells, dtype=torch.int64, device=state_map.cells.device)  # fmt: skip
        self.history: torch.Tensor | None = None  # [N, loop_window] last actions, -1 = none
        self.states: torch.Tensor | None = None  # [N, loop_window, 2] their physical states
        self.splits = torch.zeros(runs, dtype=torch.int64)  # split events that created cells
        self.ambiguous_triggers = torch.zeros(runs, dtype=torch.int64)
        self.loop_triggers = torch.zeros(runs, dtype=torch.int64)
        self.mixed_triggers = torch.zeros(runs, dtype=torch.int64)  # failures of mixed (cell, action)s
        self.refused = torch.zeros(runs, dtype=torch.int64)  # splits refused at capacity
        if loop_window is not None:
            self._patterns = _turn_patterns(loop_window)

    def _per_run(self, flags: torch.Tensor) -> torch.Tensor:
        """Counts of True per run of ``[N]`` flags (rows run-major)."""
        return flags.reshape(self.map.num_runs, -1).sum(1).cpu()

    def observe(self, transition: TensorDictBase, active: torch.Tensor | None = None) -> torch.Tensor:
        """Records one step; returns the ``(run, cell)`` pairs to split, ``[K, 2]`` int64, sorted.

        ``active`` (bool, the transition's batch shape) leaves the other rows out
        entirely (runs that stand still).
        """
        physical = transition.get("physical_state")
        shape = physical.shape[:-1]
        action = transition.get("action").reshape(shape)
        reward = transition.get(("next", "reward")).reshape(shape)
        done = transition.get(("next", "done")).reshape(-1)
        cells = transition.get("state_index")
        # Checked already: the quantizer looked these states up, the env took these actions.
        self.map.record(physical, action, reward < 0, active, cells, validate=False)
        rows, device = done.numel(), done.device
        live = None if active is None else active.reshape(-1).to(device)
        trigger = torch.zeros_like(done)
        if self.split_ambiguous:
            ambiguous = transition.get("ambiguous").reshape(-1)
            ambiguous = ambiguous if live is None else ambiguous & live
            trigger = ambiguous
            self.ambiguous_triggers += self._per_run(ambiguous)
        if self.split_mixed:
            failed = (reward < 0) & self.map.mixed(cells.reshape(shape), action.long())
            failed = failed.reshape(-1) if live is None else failed.reshape(-1) & live
            trigger = trigger | failed
            self.mixed_triggers += self._per_run(failed)
        if self.loop_window is not None:
            if self.history is None or self.history.shape[0] != rows:
                self.history = torch.full((rows, self.loop_window), -1, dtype=torch.int64, device=device)
                self._patterns = self._patterns.to(device)
            history = torch.cat((self.history[:, 1:], action.reshape(-1, 1).long()), dim=1)
            if live is not None:
                history = torch.where(live.unsqueeze(-1), history, self.history)
            looping = alternating_turns(history, self._patterns)
            looping = looping if live is None else looping & live
            if self.loop_as_failure:
                if self.states is None or self.states.shape[0] != rows:
                    self.states = torch.zeros(rows, self.loop_window, 2, dtype=torch.int64, device=device)
                states = torch.cat((self.states[:, 1:], physical.reshape(-1, 1, 2).long()), dim=1)
                self.states = states if live is None else torch.where(live.view(-1, 1, 1), states, self.states)
                if bool(looping.any()):
                    # Every row's window, masked to the looping rows (the map's leading shape).
                    window_shape = (*shape, self.loop_window)
                    self.map.record(
                        self.states.reshape(*window_shape, 2),
                        history.clamp_min(0).reshape(window_shape),  # -1: unfilled, masked out
                        torch.ones(window_shape, dtype=torch.bool),
                        looping.reshape(*shape, 1).expand(window_shape),
                        validate=False,
                    )
            self.loop_triggers += self._per_run(looping)
            trigger = trigger | looping
            restart = looping | done if live is None else (looping | done) & live
            self.history = torch.where(restart.unsqueeze(-1), -1, history)
        if self.split_visits is not None:
            return self._counted(cells.reshape(-1), live, rows)
        if not self.split_enabled or not bool(trigger.any()):
            return torch.zeros(0, 2, dtype=torch.int64)
        cells = cells.reshape(-1)
        hit = trigger.nonzero().flatten()
        runs = hit // (rows // self.map.num_runs)
        keys = torch.unique((runs * self.map.max_cells + cells[hit]).cpu())  # sorted by (run, cell)
        return torch.stack((keys // self.map.max_cells, keys % self.map.max_cells), dim=-1)

    def _counted(self, cells: torch.Tensor, live: torch.Tensor | None, rows: int) -> torch.Tensor:
        """Adds the step to its cell's count; the ``(run, cell)`` pairs that reached ``split_visits``."""
        runs = torch.arange(rows, device=cells.device) // (rows // self.map.num_runs)
        keys = runs * self.map.max_cells + cells
        flat = self.visits.view(-1)
        flat.index_add_(0, keys, torch.ones_like(keys) if live is None else live.long())
        if not self.split_enabled:
            return torch.zeros(0, 2, dtype=torch.int64)
        due = flat[keys] >= self.split_visits
        if not bool(due.any()):
            return torch.zeros(0, 2, dtype=torch.int64)
        keys = torch.unique(keys[due].cpu())  # sorted by (run, cell)
        return torch.stack((keys // self.map.max_cells, keys % self.map.max_cells), dim=-1)

    def split(self, pairs: torch.Tensor) -> list[SplitResult]:
        """Splits each ``(run, cell)`` of ``pairs`` and tells the followers.

        Returns the results of the splits that created cells.
        """
        results = []
        if pairs.numel():
            device = self.map.cells.device
            halve = self.split_visits is not None
            possible = torch.ones(len(pairs), dtype=torch.bool) if halve else self.map.may_split(
                pairs[:, 1].to(device), pairs[:, 0].to(device)).cpu()  # fmt: skip
            for run, cell in pairs[possible].tolist():
                if halve:  # counted afresh, split or not (a 1 x 1 cell); a split's new ids were
                    self.visits[run, cell] = 0  # never looked up, so they start at 0 too
                try:
                    result = self.map.split(cell, run, halve=halve)
                except MapFullError as error:
                    if int(self.refused[run]) == 0:
                        _log.warning("run %d: the map is full, splits are refused from now on (%s)", run, error)
                    self.refused[run] += 1
                    continue
                if result.new_cells:
                    self.splits[run] += 1
                    results.append(result)
        if results:
            for follower in self.followers:
                follower.follow_split(results)
        return results

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Loop windows and counters (tensors only)."""
        return {
            "history": None if self.history is None else self.history.cpu().clone(),
            "states": None if self.states is None else self.states.cpu().clone(),
            "splits": self.splits.clone(),
            "ambiguous_triggers": self.ambiguous_triggers.clone(),
            "loop_triggers": self.loop_triggers.clone(),
            "mixed_triggers": self.mixed_triggers.clone(),
            "refused": self.refused.clone(),
            "visits": None if self.visits is None else self.visits.cpu().clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict` (after validating every entry).

        A counter added after a checkpoint was written (``mixed_triggers``) starts at 0,
        as the option it counts did not exist then.
        """
        runs = self.map.num_runs
        state = {"mixed_triggers": torch.zeros(runs, dtype=torch.int64), **state}
        for name in _COUNTERS:
            value = state.get(name)
            if not (isinstance(value, torch.Tensor) and value.dtype == torch.int64 and value.shape == (runs,)
                    and bool((value >= 0).all())):  # fmt: skip
                raise ValueError(f"SplitTrigger state {name!r} must be an int64 tensor [{runs}] >= 0")
        window = self.loop_window
        for name, tail in (("history", ()), ("states", (2,))):
            value = state.get(name)
            if value is not None and not (
                isinstance(value, torch.Tensor) and value.dtype == torch.int64 and window is not None
                and value.dim() == 2 + len(tail) and tuple(value.shape[1:]) == (window, *tail)
            ):  # fmt: skip
                raise ValueError(f"SplitTrigger state {name!r} must be None or int64 [N, {window}{', 2' * len(tail)}]")
        visits = state.get("visits")
        if (visits is None) != (self.visits is None) or visits is not None and not (
            isinstance(visits, torch.Tensor) and visits.dtype == torch.int64 and visits.shape == self.visits.shape
            and bool((visits >= 0).all())
        ):  # fmt: skip
            raise ValueError(f"SplitTrigger state 'visits' must be {'None' if self.visits is None else 'an int64 tensor '}"
                             f"{'' if self.visits is None else list(self.visits.shape)} (split_visits="
                             f"{self.split_visits})")  # fmt: skip
        device = self.map.cells.device
        if visits is not None:
            self.visits = visits.clone().to(device)
        self.history = None if state["history"] is None else state["history"].clone().to(device)
        self.states = None if state.get("states") is None else state["states"].clone().to(device)
        if self.loop_window is not None:
            self._patterns = self._patterns.to(device)
        for name in _COUNTERS:
            setattr(self, name, state[name].clone())
