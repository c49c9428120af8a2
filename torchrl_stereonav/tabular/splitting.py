"""When to split (section 2.3): experience lists, ambiguous states and action loops."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_stereonav.tabular.q_table import TabularQ
from torchrl_stereonav.tabular.qlambda import WatkinsQLambda
from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer, SplitResult

__all__ = ["SplitTrigger"]

TURN_LEFT, TURN_RIGHT = 0, 1


class SplitTrigger:
    """Feeds the experience lists and splits cells when the paper says so.

    For every transition, the physical state where the action was taken goes
    into the fail list of (cell, action) when the instant reward was negative,
    else into the succeed list (:meth:`HybridStateQuantizer.record`). A cell is
    then split when

    * it is *ambiguous*: all its Q values are negative (the exploration module
      flags this as ``"ambiguous"`` when choosing the action), or
    * the robot is caught in an *action loop*: its last ``loop_window`` actions
      alternate turn-left / turn-right (``L R L R`` or ``R L R L`` for the
      default window of 4), i.e. it swings back and forth over the same view
      instead of acting. The loop's cell is the one of the state the last
      action was taken in; the robot's history restarts after a trigger and at
      every episode end.

    After a split the Q table gains the new cells' rows (children inherit the
    parent's row; see :meth:`TabularQ.grow`) and every trace on the split
    cell's rows is cleared (the experience behind them is now spread over
    several cells).

    Args:
        quantizer: the map.
        q: the table (grown after each split).
        learner: whose traces on split cells are cleared (optional).

    Keyword Args:
        loop_window: length of the alternating turn pattern that counts as a loop
            (>= 2); ``None`` disables loop triggers.
        split_ambiguous: split ambiguous states.
        forgive_clean: passed to :meth:`TabularQ.grow`.
        loop_as_failure: an experiment, off by default (not the paper): also enter
            the physical states and actions of a detected loop into the fail lists,
            so that a split can separate the states where the turns loop from those
            where the same turns make progress.
    """

    def __init__(
        self,
        quantizer: HybridStateQuantizer,
        q: TabularQ,
        learner: WatkinsQLambda | None = None,
        *,
        loop_window: int | None = 4,
        split_ambiguous: bool = True,
        forgive_clean: bool = True,
        loop_as_failure: bool = False,
    ) -> None:
        if loop_window is not None and (isinstance(loop_window, bool) or not isinstance(loop_window, int)
                                        or loop_window < 2):  # fmt: skip
            raise ValueError(f"loop_window must be an int >= 2 or None, got {loop_window!r}")
        if q.num_cells != quantizer.num_cells or q.num_actions != quantizer.num_actions:
            raise ValueError(
                f"q has {q.num_cells} x {q.num_actions} values but the map {quantizer.num_cells} cells "
                f"and {quantizer.num_actions} actions"
            )
        self.quantizer, self.q, self.learner = quantizer, q, learner
        self.loop_window, self.split_ambiguous, self.forgive_clean = loop_window, split_ambiguous, forgive_clean
        self.loop_as_failure = loop_as_failure
        self.history: torch.Tensor | None = None  # [B, loop_window] last actions, -1 = none
        self._states: torch.Tensor | None = None  # [B, loop_window, 2] their physical states
        self.splits = 0  # split events that created cells
        self.ambiguous_triggers = 0
        self.loop_triggers = 0
        if loop_window is not None:
            pattern = torch.arange(loop_window) % 2
            self._patterns = torch.stack((pattern, 1 - pattern))  # L R L R .. / R L R L ..

    def observe(self, transition: TensorDictBase) -> torch.Tensor:
        """Records one step of ``B`` robots; returns the cells to split (unique ids)."""
        physical = transition.get("physical_state").reshape(-1, 2)
        action = transition.get("action").reshape(-1)
        reward = transition.get(("next", "reward")).reshape(-1)
        done = transition.get(("next", "done")).reshape(-1)
        self.quantizer.record(physical, action, reward < 0)
        cells = transition.get("state_index").reshape(-1)
        trigger = torch.zeros_like(done)
        if self.split_ambiguous:
            ambiguous = transition.get("ambiguous").reshape(-1)
            trigger = trigger | ambiguous
            self.ambiguous_triggers += int(ambiguous.sum())
        if self.loop_window is not None:
            robots = action.numel()
            if self.history is None or self.history.shape[0] != robots:
                self.history = torch.full((robots, self.loop_window), -1, dtype=torch.int64)
            self.history = torch.cat((self.history[:, 1:], action.cpu().long().unsqueeze(-1)), dim=1)
            looping = (self.history.unsqueeze(1) == self._patterns).all(-1).any(-1).to(done.device)
            if self.loop_as_failure:
                if self._states is None or self._states.shape[0] != robots:
                    self._states = torch.zeros(robots, self.loop_window, 2, dtype=torch.int64)
                self._states = torch.cat((self._states[:, 1:], physical.cpu().long().unsqueeze(1)), dim=1)
                if bool(looping.any()):
                    rows = looping.cpu()
                    self.quantizer.record(self._states[rows].reshape(-1, 2), self.history[rows].reshape(-1),
                                          torch.ones(int(rows.sum()) * self.loop_window, dtype=torch.bool))  # fmt: skip
            self.loop_triggers += int(looping.sum())
            trigger = trigger | looping
            restart = (looping | done).cpu()
            self.history = torch.where(restart.unsqueeze(-1), -1, self.history)
        if not bool(trigger.any()):
            return cells[:0]
        return torch.unique(cells[trigger])

    def split(self, cells: torch.Tensor, *, clear_traces: bool = True) -> list[SplitResult]:
        """Splits each cell, grows the Q table and clears the split cells' traces.

        Returns the results of the splits that created cells. ``clear_traces=False``
        leaves the learner's traces to the caller (the trainer's one-robot fast path
        keeps them itself).
        """
        results, touched = [], []
        cells = cells.reshape(-1)
        cells = cells[self.quantizer.may_split(cells.to(self.quantizer.boxes.device)).to(cells.device)]
        for cell in cells.tolist():
            result = self.quantizer.split(cell)
            if result.new_cells:
                self.q.grow(result, forgive_clean=self.forgive_clean)
                touched.extend(result.children)
                self.splits += 1
                results.append(result)
        if touched and clear_traces and self.learner is not None:  # one pass over the traces for all splits
            self.learner.reset_cell_traces(touched)
        return results

    def state_dict(self) -> dict:
        return {
            "history": None if self.history is None else self.history.clone(),
            "splits": self.splits,
            "ambiguous_triggers": self.ambiguous_triggers,
            "loop_triggers": self.loop_triggers,
        }

    def load_state_dict(self, state: dict) -> None:
        self.history = None if state["history"] is None else state["history"].clone()
        self.splits = int(state["splits"])
        self.ambiguous_triggers = int(state["ambiguous_triggers"])
        self.loop_triggers = int(state["loop_triggers"])
