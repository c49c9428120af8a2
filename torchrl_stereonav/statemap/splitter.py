"""The splitter: where to cut a cell, from its fail/succeed lists (section 2.3).

The cut is the kernel :func:`torchrl_stereonav.core.statemap.cut_box` (see there for
the rule: recursive, lowest weighted Gini impurity, deterministic ties); this module
is its adapter for tensors and boxes as tuples.
"""

from __future__ import annotations

import numpy as np
import torch

from torchrl_stereonav.core import statemap as kernels

__all__ = ["cut_box"]

Box = tuple[int, int, int, int]


def cut_box(fail, succeed, box: Box) -> list[Box]:
    """The parts a box ``(x0, x1, d0, d1)`` (half-open grid rectangle) is cut into.

    Args:
        fail, succeed: one run's experience grids, bool ``[num_actions, width, rows]``
            (torch tensors or NumPy arrays).
        box: the cell's rectangle.

    Returns:
        The parts' boxes (``[box]`` when nothing separates), first part first in
        the recursion's order.

    Examples:
        >>> fail = torch.zeros(1, 4, 1, dtype=torch.bool)
        >>> succeed = torch.zeros(1, 4, 1, dtype=torch.bool)
        >>> fail[0, 3, 0] = succeed[0, 0, 0] = True
        >>> cut_box(fail, succeed, (0, 4, 0, 1))
        [(0, 2, 0, 1), (2, 4, 0, 1)]
    """
    if isinstance(fail, torch.Tensor):
        fail, succeed = fail.cpu().numpy(), succeed.cpu().numpy()
    fail, succeed = np.ascontiguousarray(fail, dtype=np.bool_), np.ascontiguousarray(succeed, dtype=np.bool_)
    parts = kernels.cut_box(fail, succeed, *(int(v) for v in box))
    return [tuple(int(v) for v in part) for part in parts]
