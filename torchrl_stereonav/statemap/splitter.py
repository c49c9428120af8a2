"""The splitter: where to cut a cell, from its fail/succeed lists (section 2.3).

The paper's Figure 4 is lost; this is the design, from its text. A cell is cut
recursively. A part is cut again while one of its *ambiguous* actions (both
lists non-empty) has its fail and succeed points at two or more distinct
physical states; it stops when no action is ambiguous, or every ambiguity sits
on one physical state (the same state in both lists: no cut can help), which
includes a part of one physical state. The cut, along ``x`` or ``d'``, is the
one that best separates fail from succeed: the lowest weighted Gini impurity
``sum_a sum_side 2 F S / (F + S)`` over the ambiguous actions, among cuts with
points on both sides. Ties go to the cut whose halves are most equal in size,
then to ``x`` before ``d'``, then to the lower position, so splits are
deterministic. Every fail and succeed state of an action that an axis-aligned
cut can separate thus ends in different cells (even where no single cut lowers
the impurity, as in a 2 x 2 checkerboard of outcomes).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["cut_box"]

Box = tuple[int, int, int, int]

# Impurities closer than this are ties (they are sums of ratios of small counts).
_TOLERANCE = 1e-9


def cut_box(fail, succeed, box: Box) -> list[Box]:
    """The parts a box ``(x0, x1, d0, d1)`` (half-open grid rectangle) is cut into.

    Splits are the rare, irregular work of a step: the cut runs on the CPU, on
    NumPy views of the grids (a few hundred tiny array operations per split, each
    several times cheaper in NumPy than as torch dispatches).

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
    return _cut(fail, succeed, tuple(int(v) for v in box))


def _cut(fail: np.ndarray, succeed: np.ndarray, box: Box) -> list[Box]:
    x0, x1, d0, d1 = box
    part_fail = fail[:, x0:x1, d0:d1]
    part_succeed = succeed[:, x0:x1, d0:d1]
    flat_fail = part_fail.reshape(part_fail.shape[0], -1)
    flat_succeed = part_succeed.reshape(part_succeed.shape[0], -1)
    ambiguous = flat_fail.any(1) & flat_succeed.any(1)
    # Separable: some ambiguous action has its fail and succeed points at two or more
    # distinct physical states. Otherwise the conflict sits on one state and no cut helps.
    if not ((flat_fail[ambiguous] | flat_succeed[ambiguous]).sum(1) >= 2).any():
        return [box]
    part_fail = part_fail[ambiguous].astype(np.float64)
    part_succeed = part_succeed[ambiguous].astype(np.float64)
    best = None  # (impurity, imbalance, axis, offset)
    for axis, size in ((0, x1 - x0), (1, d1 - d0)):
        if size < 2:
            continue
        # Points per slice along the axis, then counts left of every cut 1..size-1.
        other = 2 if axis == 0 else 1
        f_slices, s_slices = part_fail.sum(other), part_succeed.sum(other)  # [A', size]
        f_left, s_left = f_slices.cumsum(1)[:, :-1], s_slices.cumsum(1)[:, :-1]
        f_right = f_slices.sum(1, keepdims=True) - f_left
        s_right = s_slices.sum(1, keepdims=True) - s_left
        impurity = (_gini(f_left, s_left) + _gini(f_right, s_right)).sum(0)  # [size-1]
        # Only cuts with points on both sides separate anything.
        valid = ((f_left + s_left).sum(0) > 0) & ((f_right + s_right).sum(0) > 0)
        if not valid.any():
            continue
        impurity = np.where(valid, impurity, np.inf)
        positions = np.arange(1, size, dtype=np.float64)
        imbalance = np.abs(2 * positions - size)
        # Lexicographic minimum: impurity (to a tolerance), then balance, then position.
        lowest = impurity.min()
        tied = impurity <= lowest + _TOLERANCE
        i = int(np.where(tied, imbalance, np.inf).argmin())
        candidate = (float(lowest), float(imbalance[i]), axis, i + 1)
        if best is None or candidate < best:
            best = candidate
    assert best is not None  # two distinct points always differ along some axis
    _, _, axis, offset = best
    if axis == 0:
        halves = [(x0, x0 + offset, d0, d1), (x0 + offset, x1, d0, d1)]
    else:
        halves = [(x0, x1, d0, d0 + offset), (x0, x1, d0 + offset, d1)]
    return _cut(fail, succeed, halves[0]) + _cut(fail, succeed, halves[1])


def _gini(fail: np.ndarray, succeed: np.ndarray) -> np.ndarray:
    """Weighted Gini impurity ``2 F S / (F + S)`` (0 where a side is empty)."""
    total = fail + succeed
    return np.where(total > 0, 2 * fail * succeed / np.maximum(total, 1), 0.0)
