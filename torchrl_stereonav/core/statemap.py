"""The hybrid state map's per-step algorithms as kernels (section 2.3).

Lookup, the fail/succeed experience lists, the split triggers' bookkeeping
(ambiguous states, action loops, visit counts) and the splitter's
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

import numba
import numpy as np

from torchrl_stereonav.core import lock_caches

__all__ = ["cut_box", "lookup_rows", "observe_rows", "record_rows", "split_cell", "split_pair"]

_KERNEL = dict(cache=True, error_model="numpy")
# Kernels that allocate nothing skip numba's reference counting: a call passing arrays
# would otherwise pay two atomic operations per array (measured 3x on a row's observation).
_LEAF = dict(_KERNEL, _nrt=False)
TURN_LEFT, TURN_RIGHT = 0, 1
# Impurities closer than this are ties (they are sums of ratios of small counts).
_TOLERANCE = 1e-9

# trigger counters, per run: [R, 4]
SPLITS, AMBIGUOUS_TRIGGERS, LOOP_TRIGGERS, REFUSED = range(4)
COUNTER_NAMES = ("splits", "ambiguous_triggers", "loop_triggers", "refused")
# the trigger's options, int64 [4] (SplitTrigger builds them): split on ambiguous states,
# the loop window (0: no loop triggers), split_visits (0: the paper's triggers), split at all
SPLIT_AMBIGUOUS, LOOP_WINDOW, SPLIT_VISITS, SPLIT_ENABLED = range(4)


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
def split_cell(grid, run, cell, cuts, children, clean):
    """Splits ``cell`` of ``run`` of the maps ``grid`` (:class:`~torchrl_stereonav.core.arrays.MapArrays`)
    by its experience lists (:func:`cut_box`) with ``cuts``
    True, or in halves across its longer side (:func:`halving`) with ``cuts`` None.

    None is a type of its own to numba, which prunes the ``is None`` tests at compile
    time: the halving variant (a count-based run's) compiles without :func:`cut_box`, and
    with it the list cuts' code (about a second of a cold start).

    The first part (lowest ``x``, then lowest ``d'``) keeps the parent's id, the others
    get the next free ids. Writes the parts' ids to ``children`` and, per part and
    action, whether the action succeeded and never failed there to ``clean``
    (``[max_parts, A]``). Returns the number of parts (1: nothing was cut), or -1 when
    the map's capacity (``boxes.shape[1]``) would be exceeded (nothing changes).
    """
    table, boxes, parents, cells, fail, succeed, counts = (grid.table, grid.boxes, grid.parents, grid.cells, grid.fail,
                                                           grid.succeed, grid.counts)  # fmt: skip
    x0, x1, d0, d1 = boxes[run, cell, 0], boxes[run, cell, 1], boxes[run, cell, 2], boxes[run, cell, 3]
    parts = np.empty((1, 4), dtype=np.int64)  # the box itself, unless a cut below
    parts[0, 0], parts[0, 1], parts[0, 2], parts[0, 3] = x0, x1, d0, d1
    if cuts is None:  # halving: the longer side's cut ((-1, 0) for a one-by-one box)
        axis, offset = halving(x0, x1, d0, d1)
        if axis >= 0:
            parts = np.empty((2, 4), dtype=np.int64)
            for i in range(2):
                parts[i, 0], parts[i, 1], parts[i, 2], parts[i, 3] = x0, x1, d0, d1
            if axis == 0:
                parts[0, 1] = parts[1, 0] = x0 + offset
            else:
                parts[0, 3] = parts[1, 2] = d0 + offset
    elif may_split(counts, run, cell):  # (pruned at compile time in the halving variant: no cut_box)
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


@numba.njit(inline="always", **_LEAF)  # inlined: a call would count references to the tuples' arrays, every row
def observe_row(grid, trigger, run, row, x_left, pseudo_disparity, cell, action, failed, done, ambiguous):
    """The trigger's bookkeeping of one robot's step (the maps ``grid``, the trigger's
    :class:`~torchrl_stereonav.core.arrays.TriggerArrays`); returns whether it asks to split ``cell``.

    Records the step's physical state in the fail (negative reward) or succeed list,
    then asks for a split on an ambiguous state and on an action loop (the history
    restarts after a loop and at an episode end), each counted in ``counters[run]``.
    With ``split_visits`` the count of steps from the cell decides instead (the paper's
    triggers are still counted). ``options``: int64 ``[4]``, indexed by
    :data:`SPLIT_AMBIGUOUS`, :data:`LOOP_WINDOW` (0: none), :data:`SPLIT_VISITS` (0: the
    paper's triggers) and :data:`SPLIT_ENABLED`.
    """
    history, visits, counters, options = trigger.history, trigger.visits, trigger.counters, trigger.options
    window, split_visits = options[LOOP_WINDOW], options[SPLIT_VISITS]
    record(grid.fail, grid.succeed, grid.counts, run, cell, action, x_left,
           grid_row(pseudo_disparity, grid.d_low, grid.table.shape[2]), failed)  # fmt: skip
    asks = False
    if options[SPLIT_AMBIGUOUS] and ambiguous:
        asks = True
        counters[run, AMBIGUOUS_TRIGGERS] += 1
    if window > 0:
        for k in range(window - 1):
            history[row, k] = history[row, k + 1]
        history[row, window - 1] = action
        looping = alternating(history, row)
        if looping:
            counters[run, LOOP_TRIGGERS] += 1
            asks = True
        if looping or done:
            for k in range(window):
                history[row, k] = -1
    if split_visits > 0:
        visits[run, cell] += 1
        return options[SPLIT_ENABLED] != 0 and visits[run, cell] >= split_visits
    return options[SPLIT_ENABLED] != 0 and asks


@numba.njit(**_LEAF)
def heapsort(values, count):
    """Sorts int64 ``values[:count]`` in place, in ``O(count log count)``."""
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


@numba.njit(**_KERNEL)
def split_pair(grid, trigger, run, cell, cuts, children, clean):
    """A trigger's split of ``(run, cell)`` with its counters (``trigger``:
    :class:`~torchrl_stereonav.core.arrays.TriggerArrays`): :func:`split_cell`, counted in
    ``splits`` when it created cells and in ``refused`` at capacity (then 0 is returned).
    A halving split (``cuts`` None: count-based) restarts the cell's visit count, split or
    not."""
    if cuts is None:  # (pruned at compile time: True in a run of the paper's triggers)
        trigger.visits[run, cell] = 0
    n = split_cell(grid, run, cell, cuts, children, clean)
    if n < 0:
        trigger.counters[run, REFUSED] += 1
        return 0
    if n > 1:
        trigger.counters[run, SPLITS] += 1
    return n


@numba.njit(**_LEAF)
def observe_rows(grid, trigger, robots, physical, cell, action, failed, done, ambiguous, active, keys):
    """:func:`observe_row` of every active row, in row order (row ``n`` in run ``n // robots``);
    writes the sorted, unique ``run * C + cell`` keys of the cells to split to ``keys``
    (int64 ``[N]``) and returns their number. Nothing is allocated."""
    max_cells = grid.counts.shape[1]
    count = np.int64(0)  # (not the literal 0: that compiles heapsort once more)
    for row in range(physical.shape[0]):
        if active[row]:
            run = row // robots
            if observe_row(grid, trigger, run, row, physical[row, 0], physical[row, 1], cell[row], action[row],
                           failed[row], done[row], ambiguous[row]):  # fmt: skip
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
