"""The hybrid state map's per-step algorithms as kernels (section 2.3).

Lookup, the fail/succeed experience lists, the split triggers' bookkeeping
(ambiguous states, action loops, mixed actions, visit counts) and the splitter's
cut, over one map per run. The arrays (see :mod:`torchrl_stereonav.statemap.map`
for their meaning) are the buffers of :class:`~torchrl_stereonav.statemap.HybridStateMap`
and :class:`~torchrl_stereonav.statemap.SplitTrigger`, passed as NumPy views:

* ``table`` int64 ``[R, W, D]``: cell id of every grid point ``(x, d' - d_low)``;
* ``boxes`` int64 ``[R, C, 4]``: each cell's half-open rectangle ``(x0, x1, d0, d1)``;
* ``parents`` int64 ``[R, C]`` (-1 for static cells), ``cells`` int64 ``[R]``;
* ``fail``, ``succeed`` bool ``[R, A, W, D]``: the experience lists;
* ``counts`` int64 ``[R, C, A, 3]``: per cell and action, the fail points, succeed
  points and distinct points (exact: the kernels record one point at a time).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from torchrl_stereonav.core import lock_caches

__all__ = ["boundary_cut", "boundary_due", "cut_box", "lookup_rows", "record_rows", "split_cell"]

_KERNEL = dict(cache=True, error_model="numpy")
# Kernels that allocate nothing skip numba's reference counting: a call passing arrays
# would otherwise pay two atomic operations per array (measured 3x on a row's observation).
_LEAF = dict(_KERNEL, _nrt=False)
TURN_LEFT, TURN_RIGHT = 0, 1
# Impurities closer than this are ties (they are sums of ratios of small counts).
_TOLERANCE = 1e-9

# boundary_cut's criteria (SplitTrigger(boundary_rule="policy" / "value" / "ks" / "variance"))
POLICY_RULE, VALUE_RULE, KS_RULE, VARIANCE_RULE = 0, 1, 2, 3

# trigger counters, per run: [R, 5]
SPLITS, AMBIGUOUS_TRIGGERS, LOOP_TRIGGERS, MIXED_TRIGGERS, REFUSED = range(5)
COUNTER_NAMES = ("splits", "ambiguous_triggers", "loop_triggers", "mixed_triggers", "refused")


# ----------------------------------------------------------------------------- lookup


@numba.njit(**_LEAF)
def grid_row(pseudo_disparity, d_low, rows):
    """The grid row of a ``d'``: ``d' - d_low``, taken at the nearest row outside the grid
    (the open-ended first and last ``d'`` regions)."""
    d = pseudo_disparity - d_low
    if d < 0:
        return 0
    if d >= rows:
        return rows - 1
    return d


@numba.njit(**_LEAF)
def lookup(table, run, x_left, pseudo_disparity, d_low):
    """The cell of the physical state ``(x_left, d')`` in run ``run``'s map."""
    return table[run, x_left, grid_row(pseudo_disparity, d_low, table.shape[2])]


@numba.njit(**_KERNEL)
def lookup_rows(table, run_of_row, physical, d_low):
    """Cells ``[M]`` of ``[M, 2]`` physical states, row ``i`` in run ``run_of_row[i]``."""
    m = physical.shape[0]
    out = np.empty(m, dtype=np.int64)
    for i in range(m):
        out[i] = lookup(table, run_of_row[i], physical[i, 0], physical[i, 1], d_low)
    return out


# ----------------------------------------------------------------------------- experience


@numba.njit(**_LEAF)
def record(fail, succeed, counts, run, cell, action, x, d, failed):
    """Adds grid point ``(x, d)`` to the fail (``failed``) or succeed list of ``(cell, action)``."""
    had_fail, had_succeed = fail[run, action, x, d], succeed[run, action, x, d]
    if failed:
        if not had_fail:
            fail[run, action, x, d] = True
            counts[run, cell, action, 0] += 1
    elif not had_succeed:
        succeed[run, action, x, d] = True
        counts[run, cell, action, 1] += 1
    if not (had_fail or had_succeed):
        counts[run, cell, action, 2] += 1


@numba.njit(**_LEAF)
def record_rows(table, fail, succeed, counts, run_of_row, physical, action, failed, mask, d_low):
    """:func:`record` of every row where ``mask`` is True, in row order."""
    rows = table.shape[2]
    for i in range(physical.shape[0]):
        if mask[i]:
            run = run_of_row[i]
            x, d = physical[i, 0], grid_row(physical[i, 1], d_low, rows)
            record(fail, succeed, counts, run, table[run, x, d], action[i], x, d, failed[i])


@numba.njit(**_LEAF)
def count_cell(fail, succeed, counts, boxes, run, cell):
    """Recounts the experience points of one cell from the grids."""
    x0, x1, d0, d1 = boxes[run, cell, 0], boxes[run, cell, 1], boxes[run, cell, 2], boxes[run, cell, 3]
    for a in range(fail.shape[1]):
        f = s = u = 0
        for x in range(x0, x1):
            for d in range(d0, d1):
                is_fail, is_succeed = fail[run, a, x, d], succeed[run, a, x, d]
                f += is_fail
                s += is_succeed
                u += is_fail or is_succeed
        counts[run, cell, a, 0], counts[run, cell, a, 1], counts[run, cell, a, 2] = f, s, u


@numba.njit(**_LEAF)
def count_all(fail, succeed, counts, boxes, cells):
    """Recounts every cell of every run (after a load)."""
    for run in range(cells.shape[0]):
        for cell in range(cells[run]):
            count_cell(fail, succeed, counts, boxes, run, cell)


@numba.njit(**_LEAF)
def may_split(counts, run, cell):
    """False where a split certainly finds nothing to cut: no action of the cell has
    fail and succeed points at two or more distinct physical states."""
    for a in range(counts.shape[2]):
        if counts[run, cell, a, 0] > 0 and counts[run, cell, a, 1] > 0 and counts[run, cell, a, 2] >= 2:
            return True
    return False


@numba.njit(**_LEAF)
def is_mixed(counts, run, cell, action):
    """The (cell, action) has both fail and succeed points."""
    return counts[run, cell, action, 0] > 0 and counts[run, cell, action, 1] > 0


@numba.njit(**_KERNEL)
def mixed_rows(counts, run_of_row, cells, actions):
    """:func:`is_mixed` of every ``(run_of_row[i], cells[i], actions[i])``."""
    out = np.empty(cells.shape[0], dtype=np.bool_)
    for i in range(cells.shape[0]):
        out[i] = is_mixed(counts, run_of_row[i], cells[i], actions[i])
    return out


# ----------------------------------------------------------------------------- the cut


@numba.njit(**_LEAF)
def _gini(fail, succeed):
    """Weighted Gini impurity ``2 F S / (F + S)`` (0 where a side is empty)."""
    total = fail + succeed
    return 2.0 * fail * succeed / total if total > 0 else 0.0


@numba.njit(**_KERNEL)
def _project(grid, x0, x1, d0, d1, axis):
    """Float64 ``[A, size]``: the box's values of an ``[A, W, D]`` grid summed per slice along
    ``axis`` (0: one slice per ``x``, 1: per ``d'`` row)."""
    size = x1 - x0 if axis == 0 else d1 - d0
    out = np.zeros((grid.shape[0], size))
    for a in range(grid.shape[0]):
        for x in range(x0, x1):
            for d in range(d0, d1):
                out[a, x - x0 if axis == 0 else d - d0] += grid[a, x, d]
    return out


@numba.njit(**_KERNEL)
def _row_sums(slices):
    """Float64 ``[A]``: each row of ``[A, size]`` summed in order."""
    out = np.zeros(slices.shape[0])
    for a in range(slices.shape[0]):
        for i in range(slices.shape[1]):
            out[a] += slices[a, i]
    return out


@numba.njit(**_KERNEL)
def _best_cut(fail, succeed, x0, x1, d0, d1):
    """The cut of the box that best separates fail from succeed, ``(axis, offset)``;
    ``(-1, 0)`` when nothing separates (see :func:`cut_box`)."""
    num_actions = fail.shape[0]
    ambiguous = np.zeros(num_actions, dtype=np.bool_)
    separable = False
    for a in range(num_actions):
        any_fail = any_succeed = False
        points = 0
        for x in range(x0, x1):
            for d in range(d0, d1):
                any_fail |= fail[a, x, d]
                any_succeed |= succeed[a, x, d]
                points += fail[a, x, d] or succeed[a, x, d]
        ambiguous[a] = any_fail and any_succeed
        separable |= ambiguous[a] and points >= 2
    if not separable:
        return -1, 0
    best_impurity, best_imbalance, best_axis, best_offset = np.inf, np.inf, -1, 0
    for axis in range(2):
        size = x1 - x0 if axis == 0 else d1 - d0
        if size < 2:
            continue
        # Points per slice along the axis, per ambiguous action.
        f_slices = _project(fail, x0, x1, d0, d1, axis)
        s_slices = _project(succeed, x0, x1, d0, d1, axis)
        f_total, s_total = _row_sums(f_slices), _row_sums(s_slices)
        f_left = np.zeros(num_actions)
        s_left = np.zeros(num_actions)
        lowest, chosen_imbalance, chosen = np.inf, np.inf, -1
        impurities = np.empty(size - 1)
        for i in range(size - 1):
            impurities[i] = np.inf
        for position in range(1, size):
            left_points = right_points = 0.0
            impurity = 0.0
            for a in range(num_actions):
                if not ambiguous[a]:
                    continue
                f_left[a] += f_slices[a, position - 1]
                s_left[a] += s_slices[a, position - 1]
                f_right, s_right = f_total[a] - f_left[a], s_total[a] - s_left[a]
                impurity += _gini(f_left[a], s_left[a]) + _gini(f_right, s_right)
                left_points += f_left[a] + s_left[a]
                right_points += f_right + s_right
            # Only cuts with points on both sides separate anything.
            if left_points > 0 and right_points > 0:
                impurities[position - 1] = impurity
                lowest = min(lowest, impurity)
        if lowest == np.inf:
            continue
        # Lexicographic minimum: impurity (to a tolerance), then balance, then position.
        for position in range(1, size):
            if impurities[position - 1] <= lowest + _TOLERANCE:
                imbalance = abs(2.0 * position - size)
                if imbalance < chosen_imbalance:
                    chosen_imbalance, chosen = imbalance, position
        better = best_axis < 0 or lowest < best_impurity or (
            lowest == best_impurity and chosen_imbalance < best_imbalance)  # x (axis 0) wins other ties
        if better:
            best_impurity, best_imbalance, best_axis, best_offset = lowest, chosen_imbalance, axis, chosen
    return best_axis, best_offset


@numba.njit(**_KERNEL)
def cut_box(fail, succeed, x0, x1, d0, d1):
    """The parts ``[P, 4]`` a box is cut into, in the recursion's order (first part first).

    The paper's Figure 4 is lost; this is the design, from its text. A cell is cut
    recursively. A part is cut again while one of its *ambiguous* actions (both lists
    non-empty) has its fail and succeed points at two or more distinct physical
    states; it stops when no action is ambiguous, or every ambiguity sits on one
    physical state (no cut can help). The cut, along ``x`` or ``d'``, is the one that
    best separates fail from succeed: the lowest weighted Gini impurity
    ``sum_a sum_side 2 F S / (F + S)`` over the ambiguous actions, among cuts with
    points on both sides. Ties go to the cut whose halves are most equal in size, then
    to ``x`` before ``d'``, then to the lower position, so splits are deterministic.

    ``fail``, ``succeed``: one run's bool ``[A, W, D]`` grids.
    """
    capacity = (x1 - x0) * (d1 - d0) + 1  # parts never outnumber the box's grid points
    stack = np.empty((capacity, 4), dtype=np.int64)
    parts = np.empty((capacity, 4), dtype=np.int64)
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3] = x0, x1, d0, d1
    top, count = 1, 0
    while top > 0:
        top -= 1
        bx0, bx1, bd0, bd1 = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3]
        axis, offset = _best_cut(fail, succeed, bx0, bx1, bd0, bd1)
        if axis < 0:
            parts[count, 0], parts[count, 1], parts[count, 2], parts[count, 3] = bx0, bx1, bd0, bd1
            count += 1
            continue
        # The second half waits below the first.
        stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3] = bx0, bx1, bd0, bd1
        stack[top + 1, 0], stack[top + 1, 1], stack[top + 1, 2], stack[top + 1, 3] = bx0, bx1, bd0, bd1
        if axis == 0:
            stack[top, 0], stack[top + 1, 1] = bx0 + offset, bx0 + offset
        else:
            stack[top, 2], stack[top + 1, 3] = bd0 + offset, bd0 + offset
        top += 2
    return parts[:count]


@numba.njit(**_LEAF)
def halving(x0, x1, d0, d1):
    """The cut that halves a box across its longer side (x on a tie), ``(axis, offset)``
    from the box's low edge; ``(-1, 0)`` for a one-by-one box (count-based splitting, AdaQL)."""
    if x1 - x0 >= d1 - d0 and x1 - x0 > 1:
        return 0, (x1 - x0) // 2
    if d1 - d0 > 1:
        return 1, (d1 - d0) // 2
    return -1, 0


@numba.njit(**_KERNEL)
def boundary_cut(target_sum, target_count, x0, x1, d0, d1, margin, min_count, rule=0, experiments=None):
    """The decision-boundary cut of a box, ``(axis, offset)``; ``(-1, 0)`` when none.

    Decision-boundary partitioning (Reynolds 2000), on the TD targets recorded per
    physical state and action (``target_sum``, ``target_count``: one run's float64 /
    int64 ``[A, W, D]`` grids of ``r + gamma max_a Q(s', a)``, see :func:`observe_row`).
    A cut into two halves, along ``x`` or ``d'``, is a decision boundary when the
    halves' best actions differ and each half prefers its own by more than ``margin``:
    with ``m_h(a)`` the mean target of action ``a`` over half ``h``'s points (only
    actions with ``min_count`` or more targets there count), ``b_h`` the best of them
    (the lowest action on a tie), the cut's score is
    ``min(m_L(b_L) - m_L(b_R), m_R(b_R) - m_R(b_L))``. The highest score above
    ``margin`` wins; ties (to a tolerance) go to the most equal halves, then to ``x``,
    then to the lower position, as in :func:`cut_box`.

    With ``rule`` = :data:`VALUE_RULE` the score is the value criterion of adaptive tile
    coding (Whiteson, Taylor & Stone 2007) instead: how far the halves' state values
    ``|m_L(b_L) - m_R(b_R)|`` lie apart, whatever actions they prefer. With
    :data:`KS_RULE` it is a statistical test of the two halves (:func:`ks_cut`), with
    :data:`VARIANCE_RULE` influence times variance (:func:`variance_cut`); those two need
    ``experiments`` (True): with None, the default, their code is not compiled in (a cold
    start compiles every kernel a call can reach) and asking for them raises.
    """
    if experiments is not None:  # (pruned at compile time when None)
        if rule == KS_RULE:
            return ks_cut(target_sum, target_count, x0, x1, d0, d1, margin, min_count)
        if rule == VARIANCE_RULE:
            return variance_cut(target_sum, target_count, x0, x1, d0, d1, margin, min_count)
    elif rule > VALUE_RULE:
        raise ValueError("boundary_cut: the ks and variance rules need experiments=True")
    num_actions = target_sum.shape[0]
    best_score, best_imbalance, best_axis, best_offset = margin, np.inf, -1, 0
    for axis in range(2):
        size = x1 - x0 if axis == 0 else d1 - d0
        if size < 2:
            continue
        sums = _project(target_sum, x0, x1, d0, d1, axis)
        counts = _project(target_count, x0, x1, d0, d1, axis)
        total_sum, total_count = _row_sums(sums), _row_sums(counts)
        left_sum = np.zeros(num_actions)
        left_count = np.zeros(num_actions)
        right_sum = np.zeros(num_actions)
        right_count = np.zeros(num_actions)
        for position in range(1, size):
            for a in range(num_actions):
                left_sum[a] += sums[a, position - 1]
                left_count[a] += counts[a, position - 1]
                right_sum[a] = total_sum[a] - left_sum[a]
                right_count[a] = total_count[a] - left_count[a]
            best_left = _best_mean(left_sum, left_count, min_count)
            best_right = _best_mean(right_sum, right_count, min_count)
            if best_left < 0 or best_right < 0:
                continue
            if rule == VALUE_RULE:  # the halves' state values differ
                score = abs(left_sum[best_left] / left_count[best_left] - right_sum[best_right] / right_count[best_right])
            else:  # the halves' best actions differ, each preferred by its own half
                if best_left == best_right or left_count[best_right] < min_count or right_count[best_left] < min_count:
                    continue
                score = min(left_sum[best_left] / left_count[best_left] - left_sum[best_right] / left_count[best_right],
                            right_sum[best_right] / right_count[best_right] - right_sum[best_left] / right_count[best_left])  # fmt: skip
            imbalance = abs(2.0 * position - size)
            if score > best_score + _TOLERANCE or (
                    best_axis >= 0 and score >= best_score - _TOLERANCE and imbalance < best_imbalance):  # fmt: skip
                best_score, best_imbalance, best_axis, best_offset = max(score, best_score), imbalance, axis, position
    return best_axis, best_offset


@numba.njit(**_KERNEL)
def ks_statistic(left, right):
    """The two-sample Kolmogorov-Smirnov statistic ``D = max_v |F_L(v) - F_R(v)|`` of two
    samples (sorted in place), ties handled by stepping past every equal value at once."""
    n, m = left.shape[0], right.shape[0]
    heapsort(left, n)  # (not ndarray.sort: numba's quicksort costs seconds of compiling per type)
    heapsort(right, m)
    i = j = 0
    distance = 0.0
    while i < n and j < m:
        value = min(left[i], right[j])
        while i < n and left[i] == value:
            i += 1
        while j < m and right[j] == value:
            j += 1
        distance = max(distance, abs(i / n - j / m))
    return distance


@numba.njit(**_KERNEL)
def ks_cut(target_sum, target_count, x0, x1, d0, d1, critical, min_count):
    """The statistical cut of a box, ``(axis, offset)``; ``(-1, 0)`` when none.

    After Continuous U-Tree (Uther & Veloso 1998): the candidate cuts are the box's two
    halvings (along ``x`` and along ``d'``, at the midpoint :func:`halving` uses); for each
    and each action, the samples of a half are its physical states' mean TD targets
    (``target_sum / target_count``, states with none left out), and the two halves are
    compared by the two-sample Kolmogorov-Smirnov test: the score is
    ``D sqrt(n m / (n + m))`` (``n``, ``m`` the halves' sample sizes, each at least
    ``min_count``), which for samples of one distribution follows Kolmogorov's law
    (1.36 is its 5% point, 1.63 its 1%). The cut with the highest score over the actions
    above ``critical`` wins (``x`` on a tie). The samples are per state means, not every
    return: the trigger keeps sums and counts."""
    best_score, best_axis, best_offset = critical, -1, 0
    left = np.empty((x1 - x0) * (d1 - d0))  # scratch, refilled per candidate and action
    right = np.empty((x1 - x0) * (d1 - d0))
    for axis in range(2):
        size = x1 - x0 if axis == 0 else d1 - d0
        if size < 2:
            continue
        offset = size // 2
        for a in range(target_sum.shape[0]):
            n = m = 0
            for x in range(x0, x1):
                for d in range(d0, d1):
                    if target_count[a, x, d] > 0:
                        mean = target_sum[a, x, d] / target_count[a, x, d]
                        if (x - x0 if axis == 0 else d - d0) < offset:
                            left[n] = mean
                            n += 1
                        else:
                            right[m] = mean
                            m += 1
            if n < min_count or m < min_count:
                continue
            score = ks_statistic(left[:n], right[:m]) * math.sqrt(n * m / (n + m))
            if score > best_score + _TOLERANCE:
                best_score, best_axis, best_offset = score, axis, offset
    return best_axis, best_offset


@numba.njit(**_KERNEL)
def variance_cut(target_sum, target_count, x0, x1, d0, d1, margin, min_count):
    """The influence-times-variance halving of a box, ``(axis, offset)``; ``(-1, 0)`` when none.

    After Munos & Moore (2002, variable resolution discretization): a cell is refined
    where its value varies most, weighted by how much it matters. Here the value of a
    physical state is its best mean TD target over the actions
    (``max_a target_sum / target_count``, actions with targets there), the variance is
    that value's variance over the cell's states, each weighted by its targets of every
    action, and the influence is the cell's share of all of the run's recorded targets
    (its undiscounted occupancy: Munos & Moore compute a discounted influence from a
    model, which the trigger does not keep). With ``min_count`` or more states with
    targets and ``share * sqrt(variance)`` above ``margin`` (reward units) the cell is
    halved across its longer side (:func:`halving`)."""
    num_actions = target_sum.shape[0]
    total = 0.0
    for a in range(num_actions):
        for x in range(target_count.shape[1]):
            for d in range(target_count.shape[2]):
                total += target_count[a, x, d]
    weight = mean = square = 0.0
    states = 0
    for x in range(x0, x1):
        for d in range(d0, d1):
            count, value, seen = 0.0, 0.0, False
            for a in range(num_actions):
                if target_count[a, x, d] > 0:
                    mean_a = target_sum[a, x, d] / target_count[a, x, d]
                    value = mean_a if not seen else max(value, mean_a)
                    seen = True
                    count += target_count[a, x, d]
            if seen:
                states += 1
                weight += count
                mean += count * value
                square += count * value * value
    if states < min_count or total == 0.0:
        return -1, 0
    mean /= weight
    variance = max(square / weight - mean * mean, 0.0)
    if weight / total * math.sqrt(variance) <= margin:
        return -1, 0
    return halving(x0, x1, d0, d1)


@numba.njit(**_LEAF)
def _best_mean(sums, counts, min_count):
    """The action with the highest mean ``sums / counts`` among those with ``min_count``
    or more samples (the lowest on a tie); -1 when none has."""
    best, best_mean = -1, 0.0
    for a in range(sums.shape[0]):
        if counts[a] >= min_count:
            mean = sums[a] / counts[a]
            if best < 0 or mean > best_mean:
                best, best_mean = a, mean
    return best


@numba.njit(**_LEAF)
def untried_actions(counts, run, children, count, out):
    """Per part ``children[i]`` (``i < count``) of a split of ``run`` and action ``a``: whether
    the part holds neither a failure nor a success of ``a`` (``counts[run, part, a, 0]`` and
    ``[..., 1]`` are 0), written to ``out[i, a]``. A learner may forgive an inherited negative
    value of such an action: the part has not tried it (its parent failed it elsewhere)."""
    for i in range(count):
        for a in range(counts.shape[2]):
            out[i, a] = counts[run, children[i], a, 0] == 0 and counts[run, children[i], a, 1] == 0


@numba.njit(**_KERNEL)
def split_cell(table, boxes, parents, cells, fail, succeed, counts, run, cell, cuts, children, clean,
               cut_axis=-1, cut_offset=0):  # fmt: skip
    """Splits ``cell`` of ``run`` in two at ``cut_offset`` along ``cut_axis`` (0: ``x``,
    1: ``d'``; a :func:`boundary_cut`) when that is >= 0, otherwise by its experience
    lists (:func:`cut_box`) with ``cuts`` True, or in halves (:func:`halving`) with ``cuts`` None.

    None is a type of its own to numba, which prunes the ``is None`` tests at compile
    time: the halving variant (a count-based run's) compiles without :func:`cut_box`, and
    with it the list cuts' code (about a second of a cold start).

    The first part (lowest ``x``, then lowest ``d'``) keeps the parent's id, the others
    get the next free ids. Writes the parts' ids to ``children`` and, per part and
    action, whether the action succeeded and never failed there to ``clean``
    (``[max_parts, A]``). Returns the number of parts (1: nothing was cut), or -1 when
    the map's capacity (``boxes.shape[1]``) would be exceeded (nothing changes).
    """
    x0, x1, d0, d1 = boxes[run, cell, 0], boxes[run, cell, 1], boxes[run, cell, 2], boxes[run, cell, 3]
    if cuts is None and cut_axis < 0:  # halving: the longer side's cut ((-1, 0) for a one-by-one box)
        cut_axis, cut_offset = halving(x0, x1, d0, d1)
    parts = np.empty((1, 4), dtype=np.int64)  # the box itself, unless a cut below
    parts[0, 0], parts[0, 1], parts[0, 2], parts[0, 3] = x0, x1, d0, d1
    if cut_axis >= 0:
        parts = np.empty((2, 4), dtype=np.int64)
        for i in range(2):
            parts[i, 0], parts[i, 1], parts[i, 2], parts[i, 3] = x0, x1, d0, d1
        if cut_axis == 0:
            parts[0, 1] = parts[1, 0] = x0 + cut_offset
        else:
            parts[0, 3] = parts[1, 2] = d0 + cut_offset
    elif cuts is not None:  # (pruned at compile time in the halving variant: no cut_box)
        if may_split(counts, run, cell):
            parts = cut_box(fail[run], succeed[run], x0, x1, d0, d1)
    n, count = parts.shape[0], cells[run]
    if n > 1 and count + n - 1 > boxes.shape[1]:
        return -1
    # Parts in (x0, d0) order (an insertion sort: the parts of one split are few).
    for i in range(1, n):
        j = i
        while j > 0 and (parts[j, 0] < parts[j - 1, 0] or (parts[j, 0] == parts[j - 1, 0] and parts[j, 2] < parts[j - 1, 2])):
            for k in range(4):
                parts[j, k], parts[j - 1, k] = parts[j - 1, k], parts[j, k]
            j -= 1
    for i in range(n):
        child = cell if i == 0 else count + i - 1
        children[i] = child
        if n > 1:
            for k in range(4):
                boxes[run, child, k] = parts[i, k]
            for x in range(parts[i, 0], parts[i, 1]):
                for d in range(parts[i, 2], parts[i, 3]):
                    table[run, x, d] = child
            if i > 0:
                parents[run, child] = cell
    if n > 1:
        cells[run] = count + n - 1
        for i in range(n):
            count_cell(fail, succeed, counts, boxes, run, children[i])
    for i in range(n):
        for a in range(counts.shape[2]):
            clean[i, a] = counts[run, children[i], a, 1] > 0 and counts[run, children[i], a, 0] == 0
    return n


# ----------------------------------------------------------------------------- triggers


@numba.njit(**_LEAF)
def alternating(history, row):
    """The actions of ``history[row]`` alternate turn left / turn right (``L R L R ..`` or
    ``R L R L ..``), the paper's action loop."""
    window = history.shape[1]
    first = history[row, 0]
    if first != TURN_LEFT and first != TURN_RIGHT:
        return False
    for k in range(1, window):
        expected = first if k % 2 == 0 else TURN_LEFT + TURN_RIGHT - first
        if history[row, k] != expected:
            return False
    return True


@numba.njit(**_LEAF)
def observe_row(table, fail, succeed, counts, history, states, visits, counters, options, d_low,
                run, row, x_left, pseudo_disparity, cell, action, failed, done, ambiguous,
                target_sum, target_count, target):  # fmt: skip
    """The trigger's bookkeeping of one robot's step; returns whether it asks to split ``cell``.

    Records the step's physical state in the fail (negative reward) or succeed list,
    then asks for a split on an ambiguous state, a failed mixed (cell, action) and an
    action loop (the history restarts after a loop and at an episode end), each
    counted in ``counters[run]``. With ``split_visits`` the count of steps from the
    cell decides instead. With ``boundary_visits`` the step's TD ``target`` is added to
    ``target_sum`` / ``target_count`` ``[R, A, W, D]`` at its physical state and action,
    and every ``boundary_visits`` steps from a cell ask for a decision-boundary split of it
    (:func:`boundary_cut`, see :func:`split_pair`); the paper's triggers still ask too.
    With ``split_visits`` and ``loop_halves`` (``options[11]``) an action loop asks for a
    split too (the cell is halved, as the counts halve it).
    ``options``: int64 ``[12]`` = (split_ambiguous, split_mixed, loop_window or 0,
    loop_as_failure, split_visits or 0, split, boundary_visits or 0, boundary_min,
    boundary_values, boundary_rule, boundary_halve_above or 0, loop_halves).
    """
    split_ambiguous, split_mixed, window = options[0], options[1], options[2]
    loop_as_failure, split_visits, enabled = options[3], options[4], options[5]
    boundary_visits = options[6]
    d = grid_row(pseudo_disparity, d_low, table.shape[2])
    record(fail, succeed, counts, run, cell, action, x_left, d, failed)
    trigger = False
    if boundary_visits > 0:
        target_sum[run, action, x_left, d] += target
        target_count[run, action, x_left, d] += 1
        visits[run, cell] += 1
        trigger = visits[run, cell] >= boundary_visits
    if split_ambiguous and ambiguous:
        trigger = True
        counters[run, AMBIGUOUS_TRIGGERS] += 1
    if split_mixed and failed and is_mixed(counts, run, cell, action):
        trigger = True
        counters[run, MIXED_TRIGGERS] += 1
    if window > 0:
        for k in range(window - 1):
            history[row, k] = history[row, k + 1]
        history[row, window - 1] = action
        looping = alternating(history, row)
        if loop_as_failure:
            for k in range(window - 1):
                states[row, k, 0], states[row, k, 1] = states[row, k + 1, 0], states[row, k + 1, 1]
            states[row, window - 1, 0], states[row, window - 1, 1] = x_left, pseudo_disparity
            if looping:  # the loop's states and turns are failures
                for k in range(window):
                    x, dk = states[row, k, 0], grid_row(states[row, k, 1], d_low, table.shape[2])
                    record(fail, succeed, counts, run, table[run, x, dk], history[row, k], x, dk, np.bool_(True))
        if looping:
            counters[run, LOOP_TRIGGERS] += 1
            trigger = True
            if split_visits > 0 and options[11]:
                visits[run, cell] = split_visits  # loop_halves: the count's split, now
        if looping or done:
            for k in range(window):
                history[row, k] = -1
    if split_visits > 0:
        visits[run, cell] += 1
        return enabled != 0 and visits[run, cell] >= split_visits
    return enabled != 0 and trigger


@numba.njit(**_LEAF)
def heapsort(values, count):
    """Sorts ``values[:count]`` (int64 or float64) in place, in ``O(count log count)``."""
    for start in range(count // 2 - 1, -1, -1):
        _sift(values, start, count)
    root = np.int64(0)  # not the literal 0: that compiles _sift once more
    for end in range(count - 1, 0, -1):
        values[0], values[end] = values[end], values[0]
        _sift(values, root, end)


@numba.njit(**_LEAF)
def _sift(values, root, end):
    while 2 * root + 1 < end:
        child = 2 * root + 1
        if child + 1 < end and values[child] < values[child + 1]:
            child += 1
        if values[root] >= values[child]:
            return
        values[root], values[child] = values[child], values[root]
        root = child


@numba.njit(**_LEAF)
def boundary_due(tvisits, options, run, cell):
    """Whether ``(run, cell)`` is due a decision-boundary check: ``boundary_visits``
    (``options[6]``) is on and the cell's steps since its last check reached it."""
    return options[6] > 0 and tvisits[run, cell] >= options[6]


@numba.njit(**_KERNEL)
def share_d_cuts(table, boxes, parents, cells, fail, succeed, counts, tvisits, tcounters, run, d0, d1, children, n,
                 out_parent, out_child, out_clean, out_untried, out_boxes):  # fmt: skip
    """``shared_d_cuts``: the d' edges a split of a cell spanning ``d0 .. d1`` made (the
    parts ``children[:n]``' ``d0``/``d1`` strictly inside it) cut every other cell of
    ``run`` across d' there too, so a d' band found in one x_left column holds in all.

    For each new edge ``v`` in ascending order, every cell whose box holds it strictly
    (``d0 < v < d1``; ids in ascending order, parts made earlier in this call included) is
    cut in two at ``v`` (:func:`split_cell` along d'), counted in ``splits``, its visit
    count restarted; at the map's capacity the cut is refused (counted in ``refused``)
    and sharing stops. Cut ``k`` is written to ``out_parent[k]`` (the id keeping the
    lower part), ``out_child[k]`` (the upper part's new id), ``out_clean[k]`` and
    ``out_untried[k]`` (``[2, A]``, the parts' clean and untried actions as
    :func:`split_cell` and :func:`untried_actions` give them right after the cut) and, when
    ``out_boxes`` has rows (``[M, 2, 4]``; ``[0, 2, 4]``: not wanted), the two boxes, for the
    table and the traces to follow in order. Returns the number of cuts."""
    edges = np.empty(2 * n, dtype=np.int64)
    ne = 0
    for i in range(n):
        for v in (boxes[run, children[i], 2], boxes[run, children[i], 3]):
            if d0 < v < d1:
                known = False
                for j in range(ne):
                    known |= edges[j] == v
                if not known:
                    edges[ne] = v
                    ne += 1
    heapsort(edges, ne)
    made = 0
    pair = np.empty(2, dtype=np.int64)
    # Arguments typed as the other callers type theirs (np.int64 / np.bool_, not literals: a
    # literal argument compiles the callee once more, a second or more of a cold start each).
    cuts, along_d, two = np.bool_(True), np.int64(1), np.int64(2)
    for j in range(ne):
        v = edges[j]
        cell = np.int64(0)
        while cell < cells[run]:
            if boxes[run, cell, 2] < v < boxes[run, cell, 3]:
                parts = split_cell(table, boxes, parents, cells, fail, succeed, counts, run, cell, cuts, pair,
                                   out_clean[made], along_d, v - boxes[run, cell, 2])  # fmt: skip
                if parts < 0:
                    tcounters[run, REFUSED] += 1
                    return made
                tcounters[run, SPLITS] += 1
                if tvisits.shape[1] == boxes.shape[1]:  # counting visits: the smaller cell starts again
                    tvisits[run, cell] = 0
                untried_actions(counts, run, pair, two, out_untried[made])
                out_parent[made], out_child[made] = pair[0], pair[1]
                if out_boxes.shape[0] > 0:
                    for i in range(2):
                        for k in range(4):
                            out_boxes[made, i, k] = boxes[run, pair[i], k]
                made += 1
            cell += 1
    return made


@numba.njit(**_KERNEL)
def split_pair(table, boxes, parents, cells, fail, succeed, counts, tvisits, tcounters, run, cell, cuts,
               children, clean, target_sum, target_count, options, settings, experiments):  # fmt: skip
    """A trigger's split of ``(run, cell)`` with its counters: :func:`split_cell`, counted in
    ``splits`` when it created cells and in ``refused`` at capacity (then 0 is returned).
    A halving split (count-based) restarts the cell's visit count, split or not. A cell
    whose steps reached ``boundary_visits`` (``options[6]``) restarts its count and is cut
    where :func:`boundary_cut` finds a decision boundary (margin ``settings[1]``, at least
    ``options[7]`` targets per action and half), or stays whole; with
    ``boundary_halve_above`` (``options[10]`` > 0), a cell whose longer side (in pixels of
    x_left or d', as :func:`halving` measures) exceeds it is halved instead. ``cuts``: None
    for a count-based (halving) run, True otherwise: the halving variant compiles without
    the list and boundary cuts (:func:`split_cell`). ``experiments``: None, or True
    for the trigger options whose code is compiled only on request (:func:`boundary_cut`'s
    ks and variance rules)."""
    axis, offset = -1, 0
    if cuts is None:  # a halving run (the boundary code below is pruned at compile time)
        tvisits[run, cell] = 0
    elif boundary_due(tvisits, options, run, cell):
        tvisits[run, cell] = 0
        x0, x1, d0, d1 = boxes[run, cell, 0], boxes[run, cell, 1], boxes[run, cell, 2], boxes[run, cell, 3]
        if options[10] > 0 and max(x1 - x0, d1 - d0) > options[10]:
            axis, offset = halving(x0, x1, d0, d1)  # boundary_halve_above: a cell this large is halved
        else:
            axis, offset = boundary_cut(target_sum[run], target_count[run], x0, x1, d0, d1, settings[1], options[7],
                                        options[9], experiments)  # fmt: skip
            if axis < 0:  # no decision boundary: the cell stays whole
                children[0] = cell
                return 1
    n = split_cell(table, boxes, parents, cells, fail, succeed, counts, run, cell, cuts, children, clean, axis,
                   offset)  # fmt: skip
    if n < 0:
        tcounters[run, REFUSED] += 1
        return 0
    if n > 1:
        tcounters[run, SPLITS] += 1
    return n


@numba.njit(**_LEAF)
def observe_rows(table, fail, succeed, counts, history, states, visits, counters, options, d_low, robots,
                 physical, cell, action, failed, done, ambiguous, active, keys,
                 target_sum, target_count, settings, q3, reward, next_cell, terminated):  # fmt: skip
    """:func:`observe_row` of every active row, in row order (row ``n`` in run ``n // robots``);
    writes the sorted, unique ``run * C + cell`` keys of the cells to split to ``keys``
    (int64 ``[N]``) and returns their number. Nothing is allocated.

    With ``boundary_visits`` a row's TD target is ``reward + gamma max_a q3[run,
    next_cell, a]`` (no bootstrap where ``terminated``; ``gamma`` = ``settings[0]``),
    read from the table as the step's update left it."""
    max_cells = counts.shape[1]
    count = np.int64(0)  # (not the literal 0: that compiles heapsort once more)
    gamma = settings[0]
    for row in range(physical.shape[0]):
        if active[row]:
            run = row // robots
            target = 0.0
            if options[6] > 0:
                best = q3[run, next_cell[row], 0]
                for a in range(1, q3.shape[2]):
                    best = max(best, q3[run, next_cell[row], a])
                target = reward[row] + (0.0 if terminated[row] else gamma * best)
            if observe_row(table, fail, succeed, counts, history, states, visits, counters, options, d_low, run, row,
                           physical[row, 0], physical[row, 1], cell[row], action[row], failed[row], done[row],
                           ambiguous[row], target_sum, target_count, target):  # fmt: skip
                keys[count] = run * max_cells + cell[row]
                count += 1
    heapsort(keys, count)
    unique = 0
    for i in range(count):
        if i == 0 or keys[i] != keys[unique - 1]:
            keys[unique] = keys[i]
            unique += 1
    return unique


@numba.njit(**_KERNEL)
def alternating_rows(history):
    """:func:`alternating` of every row of ``[M, window]`` actions."""
    out = np.empty(history.shape[0], dtype=np.bool_)
    for row in range(history.shape[0]):
        out[row] = alternating(history, row)
    return out


lock_caches(globals())  # this module's kernels' cache files, under a lock (see core/__init__.py)
