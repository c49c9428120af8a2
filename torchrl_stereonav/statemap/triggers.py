"""When to split (section 2.3): experience lists, ambiguous states and action loops."""

from __future__ import annotations

import logging
import math
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_stereonav.config import (BOUNDARY_RULES, PAPER, SHARED_D_CUTS_CONFLICT, check_choice, check_int,
                                      check_real)
from torchrl_stereonav.core import as_array
from torchrl_stereonav.core import statemap as kernels
from torchrl_stereonav.core.tabular import start_at_targets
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
        boundary_visits: an experiment, off by default (None; not the paper):
            decision-boundary splits (Reynolds 2000). Every step's TD target
            ``r + gamma max_a Q(s', a)`` (from ``values`` as the step's update left
            it; no bootstrap at a catch) is summed per physical state and action
            (``target_sum``, ``target_count``, ``[R, A, W, D]``), and every
            ``boundary_visits`` steps from a cell it is cut in two where its halves
            prefer different actions, each by more than ``boundary_margin``
            (:func:`~torchrl_stereonav.core.statemap.boundary_cut`; actions with
            fewer than ``boundary_min`` targets in a half do not count), or left
            whole. The paper's triggers (with the lists' cut) still work beside it.
            Not with ``split_visits`` (both count steps from a cell).
        boundary_margin: the least preference (in reward units) of both halves, > 0; with
            ``boundary_rule="ks"`` the critical value of the test's scaled statistic.
        boundary_min: the fewest targets of an action in a half for it to count, >= 1
            (with ``"ks"``: the fewest physical states with targets per half).
        boundary_rule: ``"policy"`` (the default: the decision boundary above),
            ``"value"``: cut where the halves' state values (their best mean targets)
            differ by more than ``boundary_margin``, whatever actions they prefer (the
            value criterion of adaptive tile coding, Whiteson, Taylor & Stone 2007), or
            ``"ks"``: cut a cell in half where, for some action, the two halves' mean TD
            targets per physical state differ in distribution by the two-sample
            Kolmogorov-Smirnov test (after Continuous U-Tree, Uther & Veloso 1998;
            :func:`~torchrl_stereonav.core.statemap.ks_cut`), or ``"variance"``: halve a
            cell whose share of the run's targets times the spread (standard deviation) of
            its states' best mean targets exceeds ``boundary_margin`` (influence times
            variance, after Munos & Moore 2002; :func:`~torchrl_stereonav.core.statemap.variance_cut`).
        boundary_values: the parts of a decision-boundary cut start at their own mean
            TD targets (per action, where they have ``boundary_min`` or more;
            :func:`~torchrl_stereonav.core.tabular.start_at_targets`) instead of the
            parent's values, after the followers took the split (an experiment).
        boundary_halve_above: an experiment (None, the default: off): with
            ``boundary_visits``, a due cell whose longer side (pixels of x_left or d', as
            the halving measures) exceeds this is halved (as ``split_visits`` halves)
            instead of checked for a decision boundary, so a coarse start is refined by
            counts until its cells are this small and by decision boundaries after (with
            ``boundary_values`` the halves too start at their own mean targets).
        loop_halves: an experiment (off by default): with ``split_visits`` and
            ``loop_window``, an action loop halves the cell of the step that completed it
            at once, as if its visit count were due.
        shared_d_cuts: an experiment (off by default; not the paper): a split's new d'
            edges cut every other cell of the run that spans them too
            (:func:`~torchrl_stereonav.core.statemap.share_d_cuts`), so a d' band found in
            one x_left column holds in every column, as the static grid's d' regions do.
            Each such cut is a split of its own (two parts, counted in ``splits``, passed to
            the followers after the split that made the edge).
        values: the :class:`~torchrl_stereonav.tabular.TabularQ` whose values make the
            targets (needed with ``boundary_visits``).
        gamma: the discount of the targets (the learner's).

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
        boundary_visits: int | None = None,
        boundary_margin: float = 100.0,
        boundary_min: int = 5,
        boundary_values: bool = False,
        boundary_rule: str = "policy",
        boundary_halve_above: int | None = None,
        loop_halves: bool = False,
        shared_d_cuts: bool = False,
        values=None,
        gamma: float = PAPER.gamma,
    ) -> None:
        state_map = getattr(state_map, "map", state_map)
        if not isinstance(state_map, HybridStateMap):
            raise TypeError(f"state_map must be a HybridStateMap (or a quantizer), got {type(state_map).__name__}")
        if loop_window is not None and (isinstance(loop_window, bool) or not isinstance(loop_window, int)
                                        or loop_window < 2):  # fmt: skip
            raise ValueError(f"loop_window must be an int >= 2 or None, got {loop_window!r}")
        for name, value in (("split_ambiguous", split_ambiguous), ("split", split), ("loop_as_failure", loop_as_failure),
                            ("split_mixed", split_mixed), ("boundary_values", boundary_values),
                            ("loop_halves", loop_halves), ("shared_d_cuts", shared_d_cuts)):  # fmt: skip
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be a bool, got {value!r}")
        if split_visits is not None and (isinstance(split_visits, bool) or not isinstance(split_visits, int)
                                         or split_visits < 1):  # fmt: skip
            raise ValueError(f"split_visits must be an int >= 1 or None, got {split_visits!r}")
        if boundary_visits is not None:
            check_int("boundary_visits", boundary_visits, 1)
            if split_visits is not None:
                raise ValueError("boundary_visits and split_visits both count a cell's steps: give at most one")
            if values is None or not hasattr(values, "array"):
                raise ValueError(f"boundary_visits needs values (the TabularQ whose values make the targets), "
                                 f"got {values!r}")  # fmt: skip
        if isinstance(boundary_margin, bool) or not isinstance(boundary_margin, (int, float)) or not (
                0 < boundary_margin < math.inf):  # fmt: skip (no upper bound: check_real would name one)
            raise ValueError(f"boundary_margin must be a finite number > 0, got {boundary_margin!r}")
        check_int("boundary_min", boundary_min, 1)
        check_choice("boundary_rule", boundary_rule, BOUNDARY_RULES)
        if loop_halves and (split_visits is None or loop_window is None):
            raise ValueError(f"loop_halves needs split_visits and loop_window (it halves a looping cell as the counts "
                             f"do), got split_visits={split_visits!r}, loop_window={loop_window!r}")  # fmt: skip
        if boundary_halve_above is not None:
            check_int("boundary_halve_above", boundary_halve_above, 1)
            if boundary_visits is None:
                raise ValueError("boundary_halve_above needs boundary_visits (it halves at the decision-boundary "
                                 "checks)")  # fmt: skip
        if shared_d_cuts and boundary_values:
            raise ValueError(SHARED_D_CUTS_CONFLICT)
        check_real("gamma", gamma, 0.0, 1.0)
        for follower in followers:
            if not isinstance(follower, SplitFollower):
                raise TypeError(f"followers must have follow_split(results), got {type(follower).__name__}")
        self.map, self.followers = state_map, list(followers)
        self.loop_window, self.split_ambiguous, self.split_enabled = loop_window, split_ambiguous, split
        self.loop_as_failure, self.split_mixed = loop_as_failure, split_mixed
        self.split_visits = split_visits
        self.boundary_visits, self.boundary_margin, self.boundary_min = boundary_visits, boundary_margin, boundary_min
        self.boundary_values, self.boundary_rule = boundary_values, boundary_rule
        self.boundary_halve_above, self.loop_halves = boundary_halve_above, loop_halves
        self.shared_d_cuts = shared_d_cuts
        # True when an option's kernel code is compiled only on request (core.statemap.split_pair's
        # ``experiments``), None otherwise: a cold start then skips compiling it.
        self.experiments = True if shared_d_cuts or boundary_rule in ("ks", "variance") else None
        # The kernels' ``cuts`` (core.statemap.split_pair): None for a count-based run, which only
        # halves, so that its kernels compile without the list and boundary cuts; True otherwise.
        self.cuts = None if split_visits is not None else True
        self.values, self.gamma = values, gamma
        runs = state_map.num_runs
        # Steps taken from each (run, cell) since the cell was made (split_visits), or since
        # its last decision-boundary check (boundary_visits).
        counting = split_visits is not None or boundary_visits is not None
        self.visits = torch.zeros(runs, state_map.max_cells, dtype=torch.int64) if counting else None
        # The TD targets per (run, action, x_left, d' row) (boundary_visits only).
        grid = (runs, state_map.num_actions, *state_map.table.shape[1:])
        self.target_sum = torch.zeros(grid, dtype=torch.float64) if boundary_visits is not None else None
        self.target_count = torch.zeros(grid, dtype=torch.int64) if boundary_visits is not None else None
        self._no_targets = (np.zeros((1, 1, 1, 1)), np.zeros((1, 1, 1, 1), dtype=np.int64))
        self._no_values = np.zeros((1, 1, 1))
        self._settings = np.array([gamma, boundary_margin], dtype=np.float64)
        self.history: torch.Tensor | None = None  # [N, loop_window] last actions, -1 = none
        self.states: torch.Tensor | None = None  # [N, loop_window, 2] their physical states
        # Per run: splits that created cells, ambiguous, loop and mixed triggers, splits
        # refused at capacity (the columns of ``counters``, also as named views).
        self.counters = torch.zeros(runs, len(_COUNTERS), dtype=torch.int64)
        self._no_visits = torch.zeros(runs, 1, dtype=torch.int64)  # what the kernels get without split_visits
        self._options = np.array([split_ambiguous, split_mixed, loop_window or 0, loop_as_failure, split_visits or 0,
                                  split, boundary_visits or 0, boundary_min, boundary_values,
                                  BOUNDARY_RULES.index(boundary_rule), boundary_halve_above or 0, loop_halves,
                                  shared_d_cuts],
                                 dtype=np.int64)  # fmt: skip

    splits = property(lambda self: self.counters[:, 0], doc="Splits that created cells, per run.")
    ambiguous_triggers = property(lambda self: self.counters[:, 1], doc="Ambiguous-state triggers, per run.")
    loop_triggers = property(lambda self: self.counters[:, 2], doc="Action-loop triggers, per run.")
    mixed_triggers = property(lambda self: self.counters[:, 3], doc="Failed mixed (cell, action) triggers, per run.")
    refused = property(lambda self: self.counters[:, 4], doc="Splits refused at the map's capacity, per run.")

    def warn_full(self, refused_before: torch.Tensor) -> None:
        """Logs, once per run, that its map is full: for the runs whose ``refused`` count
        has left 0 since ``refused_before`` (a copy taken before some splits)."""
        for run in ((self.refused > 0) & (refused_before == 0)).nonzero().flatten().tolist():
            _log.warning("run %d: the map is full (max_cells=%d), splits are refused from now on", run,
                         self.map.max_cells)  # fmt: skip

    def ensure_rows(self, rows: int) -> None:
        """Makes the loop windows of ``rows`` robots (they restart on a change of the robot count)."""
        window = self.loop_window or 1
        if self.history is None or self.history.shape[0] != rows:
            self.history = torch.full((rows, window), -1, dtype=torch.int64)
            self.states = torch.zeros(rows, window, 2, dtype=torch.int64)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """NumPy views of ``(history, states, visits, counters, options, target_sum,
        target_count, settings)`` for the kernels (:meth:`ensure_rows` first)."""
        visits = self.visits if self.visits is not None else self._no_visits
        return (self.history.numpy(), self.states.numpy(), visits.numpy(), self.counters.numpy(), self._options,
                *self._targets(), self._settings)  # fmt: skip

    def _targets(self) -> tuple[np.ndarray, np.ndarray]:
        if self.target_sum is None:
            return self._no_targets
        return self.target_sum.numpy(), self.target_count.numpy()

    def observe(self, transition: TensorDictBase, active: torch.Tensor | None = None) -> torch.Tensor:
        """Records one step; returns the ``(run, cell)`` pairs to split, ``[K, 2]`` int64, sorted.

        ``active`` (bool, the transition's batch shape) leaves the other rows out
        entirely (runs that stand still).
        """
        physical = transition.get("physical_state")
        rows = physical.shape[:-1].numel()
        self.ensure_rows(rows)
        ambiguous = transition.get("ambiguous", None) if self.split_ambiguous else None
        table, _, _, _, fail, succeed, counts = self.map.arrays()
        keys = np.empty(rows, dtype=np.int64)
        history, states, visits, counters, options, target_sum, target_count, settings = self.arrays()
        if self.boundary_visits is not None:
            values = self.values.array()
            next_cell = as_array(transition.get(("next", "state_index")), np.int64, rows)
            terminated = as_array(transition.get(("next", "terminated")), np.bool_, rows)
        else:
            values, next_cell, terminated = self._no_values, np.zeros(rows, np.int64), np.zeros(rows, np.bool_)
        reward = as_array(transition.get(("next", "reward")), np.float64, rows)
        count = kernels.observe_rows(
            table, fail, succeed, counts, history, states, visits, counters, options, self.map.d_low,
            rows // self.map.num_runs,
            as_array(physical, np.int64, rows, 2), as_array(transition.get("state_index"), np.int64),
            as_array(transition.get("action"), np.int64), reward < 0,
            as_array(transition.get(("next", "done")), np.bool_),
            np.zeros(rows, dtype=np.bool_) if ambiguous is None else as_array(ambiguous, np.bool_),
            np.ones(rows, dtype=np.bool_) if active is None else as_array(active, np.bool_), keys,
            target_sum, target_count, settings, values, reward, next_cell, terminated,
        )  # fmt: skip
        keys = keys[:count]
        return torch.from_numpy(np.stack((keys // self.map.max_cells, keys % self.map.max_cells), axis=-1))

    def split(self, pairs: torch.Tensor) -> list[SplitResult]:
        """Splits each ``(run, cell)`` of ``pairs`` and tells the followers.

        Returns the results of the splits that created cells.
        """
        results = []
        arrays, counters = self.map.arrays(), self.counters.numpy()
        visits = (self.visits if self.visits is not None else self._no_visits).numpy()
        target_sum, target_count = self._targets()
        children = np.empty(self.map.max_cells, dtype=np.int64)
        clean = np.empty((self.map.max_cells, self.map.num_actions), dtype=np.bool_)
        refused = self.refused.clone()
        restart = []  # the decision-boundary cuts whose parts start at their own targets
        if self.shared_d_cuts:
            capacity, actions = self.map.max_cells, self.map.num_actions
            shared = (np.empty(capacity, dtype=np.int64), np.empty(capacity, dtype=np.int64),
                      np.empty((capacity, 2, actions), dtype=np.bool_), np.empty((capacity, 2, actions), dtype=np.bool_),
                      np.empty((capacity, 2, 4), dtype=np.int64))  # fmt: skip
        for run, cell in pairs.tolist():  # (a cell with nothing to cut comes back whole)
            boundary = kernels.boundary_due(visits, self._options, run, cell)  # before split_pair restarts the count
            d0, d1 = int(arrays[1][run, cell, 2]), int(arrays[1][run, cell, 3])
            parts = kernels.split_pair(*arrays, visits, counters, run, cell, self.cuts, children, clean, target_sum,
                                       target_count, self._options, self._settings, self.experiments)  # fmt: skip
            if parts > 1:
                results.append(self.map.result(run, cell, children[:parts], clean[:parts]))
                if boundary and self.boundary_values:
                    restart.append((run, children[:parts].copy()))
                if self.shared_d_cuts:
                    made = kernels.share_d_cuts(*arrays, visits, counters, run, d0, d1, children, parts, *shared)
                    for k in range(made):
                        parent = int(shared[0][k])
                        results.append(SplitResult(run, parent, (parent, int(shared[1][k])),
                                                   torch.from_numpy(shared[4][k].copy()),
                                                   torch.from_numpy(shared[2][k].copy()),
                                                   torch.from_numpy(shared[3][k].copy())))  # fmt: skip
        self.warn_full(refused)
        if results:
            for follower in self.followers:
                follower.follow_split(results)
        if restart:
            q3, boxes = self.values.array(), self.map.arrays()[1]
            for run, parts in restart:
                start_at_targets(q3, target_sum, target_count, boxes, run, parts, len(parts), self.boundary_min)
        return results

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Loop windows and counters (tensors only)."""
        state = {name: self.counters[:, k].clone() for k, name in enumerate(_COUNTERS)}
        state.update(history=None if self.history is None else self.history.clone(),
                     states=None if self.states is None else self.states.clone(),
                     visits=None if self.visits is None else self.visits.clone())  # fmt: skip
        if self.target_sum is not None:  # (absent without boundary_visits: older checkpoints load as they were)
            state.update(target_sum=self.target_sum.clone(), target_count=self.target_count.clone())
        return state

    @staticmethod
    def select_run_state(state: dict, run: int, runs: int, robots: int) -> dict:
        """Run ``run``'s part of a :meth:`state_dict` of ``runs`` runs of ``robots`` robots:
        its counters and visit counts, and its robots' loop windows."""
        rows = slice(run * robots, (run + 1) * robots)

        def part(key, value):
            if value is None:
                return None
            if key in ("history", "states"):  # per robot
                return value[rows].clone()
            return value[run : run + 1].clone() if value.dim() and value.shape[0] == runs else value

        return {key: part(key, value) for key, value in state.items()}

    @staticmethod
    def concat_run_states(states: list[dict], runs: list[int], robots: int) -> dict:
        """The inverse of :meth:`select_run_state`: the runs of ``states`` one after another
        (state ``i`` of ``runs[i]`` runs). A run whose loop windows have not started yet gets
        the windows its first step starts (no action, no state)."""
        unfilled = {"history": -1, "states": 0}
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
        history, states = state.get("history"), state.get("states")
        if (history is None) != (states is None):
            raise ValueError("SplitTrigger state 'history' and 'states' must both be None or both tensors")
        if history is not None and not (
            isinstance(history, torch.Tensor) and history.dtype == torch.int64 and history.dim() == 2
            and history.shape[1] == window and isinstance(states, torch.Tensor) and states.dtype == torch.int64
            and tuple(states.shape) == (history.shape[0], window, 2)
        ):  # fmt: skip
            raise ValueError(f"SplitTrigger state 'history' / 'states' must be None or int64 [N, {window}] / "
                             f"[N, {window}, 2]")  # fmt: skip
        visits = state.get("visits")
        if (visits is None) != (self.visits is None) or visits is not None and not (
            isinstance(visits, torch.Tensor) and visits.dtype == torch.int64 and visits.shape == self.visits.shape
            and bool((visits >= 0).all())
        ):  # fmt: skip
            raise ValueError(f"SplitTrigger state 'visits' must be {'None' if self.visits is None else 'an int64 tensor '}"
                             f"{'' if self.visits is None else list(self.visits.shape)} (split_visits="
                             f"{self.split_visits}, boundary_visits={self.boundary_visits})")  # fmt: skip
        for name, dtype in (("target_sum", torch.float64), ("target_count", torch.int64)):
            mine, value = getattr(self, name), state.get(name)
            if (mine is None) != (value is None) or mine is not None and not (
                isinstance(value, torch.Tensor) and value.dtype == dtype and value.shape == mine.shape
                and bool(torch.isfinite(value).all() if dtype == torch.float64 else (value >= 0).all())
            ):  # fmt: skip
                raise ValueError(f"SplitTrigger state {name!r} must be "
                                 f"{'absent' if mine is None else f'a finite {dtype} tensor {list(mine.shape)}'} "
                                 f"(boundary_visits={self.boundary_visits})")  # fmt: skip
        if visits is not None:
            self.visits = visits.clone()
        if self.target_sum is not None:
            self.target_sum, self.target_count = state["target_sum"].clone(), state["target_count"].clone()
        self.history = None if history is None else history.clone()
        self.states = None if states is None else states.clone()
        for k, name in enumerate(_COUNTERS):
            self.counters[:, k] = state[name]
