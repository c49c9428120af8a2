"""How the map tells the rest of the learner about a split.

A split changes which cell a physical state belongs to. Everything that keeps
per-cell data follows it. The Q table and the learner's traces follow inside the split
kernel (:func:`torchrl_stereonav.core.loop.split_and_follow`, the same call in the fused
loop and in :meth:`~torchrl_stereonav.statemap.SplitTrigger.split`); anything else
follows through :meth:`SplitFollower.follow_split`, which receives the
:class:`SplitResult` of every split of a step, in order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import torch

__all__ = ["MapFullError", "SplitFollower", "SplitResult"]


class MapFullError(ValueError):
    """A split would need more cells than the map's ``max_cells`` capacity."""


@dataclass(frozen=True)
class SplitResult:
    """What one split did.

    Attributes:
        run: the run whose map was split (0 for a map without runs).
        parent: the cell that was split (it keeps its id for the first part).
        children: ids of all parts, ``children[0] == parent``; ``(parent,)`` when
            nothing was split.
        boxes: ``[len(children), 4]`` rectangles ``(x0, x1, d0, d1)`` (half-open,
            in grid coordinates: ``d`` is ``d' - d_low``).
        clean_actions: ``[len(children), num_actions]`` bool: the action has
            succeeded and never failed anywhere in that part. A learner may use
            it to forgive an inherited negative Q value of such an action.
        untried_actions: ``[len(children), num_actions]`` bool: the part holds neither a
            failure nor a success of the action (None: not given). A learner may forgive
            an inherited negative value of such an action too.
    """

    run: int
    parent: int
    children: tuple[int, ...]
    boxes: torch.Tensor
    clean_actions: torch.Tensor
    untried_actions: torch.Tensor | None = None

    @property
    def new_cells(self) -> tuple[int, ...]:
        """The ids created by the split (all children but the first)."""
        return self.children[1:]


@runtime_checkable
class SplitFollower(Protocol):
    """Anything that keeps per-cell state and must follow the map's splits."""

    def follow_split(self, results: Sequence[SplitResult]) -> None:
        """Updates per-cell state after ``results`` (the splits of one step, in order)."""
