"""The paper's action rule and Watkins' Q(lambda) on a table, as kernels.

The table is ``q`` float64 ``[R * C * A]`` (flat; row ``run * C + cell``), the
layout of :class:`~torchrl_stereonav.tabular.TabularQ`'s ``[R, C, A]`` parameter.
Traces are sparse, per robot: ``trace_index`` int64 ``[N, capacity]`` (flat table
entries), ``trace_value`` float64 ``[N, capacity]`` and ``trace_length`` int64
``[N]``; only the first ``trace_length[n]`` slots of robot ``n`` are live.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from torchrl_stereonav.core import lock_caches
from torchrl_stereonav.core.rng import uniform

__all__ = ["ALPHA", "ALPHA_VISITS", "DRAWS_PER_DECISION", "GAMMA", "LAMBDA", "NUM_ACTIONS", "PAIR_CREDIT", "TRACE_KIND",
           "choose", "choose_rows", "clear_cells", "inherit", "qlambda_rows"]  # fmt: skip

_KERNEL = dict(cache=True, error_model="numpy")
# Kernels that allocate nothing skip numba's reference counting: a call passing arrays
# would otherwise pay two atomic operations per array (measured 3x on a row's observation).
_LEAF = dict(_KERNEL, _nrt=False)

DRAWS_PER_DECISION = 3
"""Numbers one exploratory decision takes from its run's stream: the tie-break (or the
random action of an ambiguous state), the explore chance, the pick among the others."""

ACCUMULATING, REPLACING, REPLACING_CLEAR = 0, 1, 2
OK, NON_FINITE, TRACE_FULL = 0, 1, 2

# The learner's settings, float64 [3], and options, int64 [4]
# (:class:`~torchrl_stereonav.core.arrays.LearnerArrays`; WatkinsQLambda builds them).
ALPHA, GAMMA, LAMBDA = 0, 1, 2
TRACE_KIND, ALPHA_VISITS, PAIR_CREDIT, NUM_ACTIONS = 0, 1, 2, 3


# ----------------------------------------------------------------------------- the action rule


@numba.njit(**_LEAF)
def choose(values, row, key, counter, greedy_prob, random_ambiguous):
    """The paper's rule for one state (section 2.3); returns ``(action, ambiguous, counter)``.

    * Actions with a negative value are avoided while any non-negative one exists.
    * Among the allowed actions the best is taken with probability ``greedy_prob``
      (the paper's epsilon, 0.8), otherwise one of the other allowed actions,
      uniformly ("others share the remaining opportunities"); with a single allowed
      action, that one. Ties for the best value are broken uniformly.
    * When every value is negative the state is *ambiguous*: the action is uniform
      over all actions (``random_ambiguous``, the paper's training rule) or the least
      bad one (greedy tests).

    Takes :data:`DRAWS_PER_DECISION` numbers of the stream ``key`` from ``counter``.
    """
    num_actions = values.shape[1]
    u_tie = uniform(key, counter)
    u_chance = uniform(key, counter + 1)
    u_other = uniform(key, counter + 2)
    counter += DRAWS_PER_DECISION
    best = values[row, 0]
    allowed = 0
    for a in range(num_actions):
        best = max(best, values[row, a])
        allowed += values[row, a] >= 0
    ambiguous = allowed == 0
    if ambiguous and random_ambiguous:
        return int(u_tie * num_actions), True, counter
    # The best value is the best allowed one: >= 0 while any action is allowed, and every
    # action is allowed when none is.
    tied = 0
    for a in range(num_actions):
        tied += values[row, a] == best
    pick, greedy = int(u_tie * tied), 0
    for a in range(num_actions):
        if values[row, a] == best:
            if pick == 0:
                greedy = a
                break
            pick -= 1
    if greedy_prob >= 1.0 or u_chance < greedy_prob:
        return greedy, ambiguous, counter
    others = (num_actions if ambiguous else allowed) - 1
    if others == 0:
        return greedy, ambiguous, counter
    pick = int(u_other * others)
    for a in range(num_actions):
        if a != greedy and (ambiguous or values[row, a] >= 0):
            if pick == 0:
                return a, ambiguous, counter
            pick -= 1
    return greedy, ambiguous, counter


@numba.njit(**_LEAF)
def first_best(values, row):
    """``(action, ambiguous)`` without randomness: the best allowed action, the least bad
    one in an ambiguous state, ties to the lowest index (TorchRL's deterministic types)."""
    best, action, allowed = values[row, 0], 0, values[row, 0] >= 0
    for a in range(1, values.shape[1]):
        allowed = allowed or values[row, a] >= 0
        if values[row, a] > best:
            best, action = values[row, a], a
    return action, not allowed


@numba.njit(**_KERNEL)
def choose_rows(values, keys, counters, rows_per_run, active, greedy_prob, random_ambiguous, deterministic):
    """:func:`choose` (or :func:`first_best`) for ``[N, A]`` values, row ``n`` in run
    ``n // rows_per_run``; runs where ``active`` (bool ``[R]``) is False draw nothing
    and get their first best action. Returns ``(action, ambiguous)``."""
    n = values.shape[0]
    action = np.empty(n, dtype=np.int64)
    ambiguous = np.empty(n, dtype=np.bool_)
    for row in range(n):
        run = row // rows_per_run
        if deterministic or not active[run]:
            action[row], ambiguous[row] = first_best(values, row)
        else:
            action[row], ambiguous[row], counters[run] = choose(values, row, keys[run], counters[run], greedy_prob,
                                                                random_ambiguous)  # fmt: skip
    return action, ambiguous


# ----------------------------------------------------------------------------- Watkins Q(lambda)


@numba.njit(**_LEAF)
def _step_size(alpha, alpha_visits, visits, entry):
    """``alpha``, or ``alpha * k / (k + n)`` with ``n`` the entry's earlier visits."""
    if alpha_visits == 0:
        return alpha
    return alpha * alpha_visits / (alpha_visits + visits[entry])


@numba.njit(**_LEAF)
def _append(trace_index, trace_value, trace_length, row, state, visited, kind, num_actions):
    """Puts the visited pair on robot ``row``'s trace (accumulating: a new slot of 1;
    replacing: its slot set to 1; replacing_clear: also the cell's other actions to 0).
    Returns False when the trace is full."""
    length = trace_length[row]
    slot = -1
    if kind != ACCUMULATING:
        for j in range(length):
            entry = trace_index[row, j]
            if entry == visited:
                slot = j
            elif kind == REPLACING_CLEAR and entry // num_actions == state:
                trace_value[row, j] = 0.0
    if slot < 0:
        if length >= trace_index.shape[1]:
            return False
        slot = length
        trace_index[row, slot] = visited
        trace_length[row] = length + 1
    trace_value[row, slot] = 1.0
    return True


@numba.njit(**_LEAF)
def _share(trace_index, trace_value, trace_length, shares, marks, stamp, row, own, by):
    """Adds ``by`` to the count of robots that update each entry robot ``row`` updates this
    step: its live trace entries (each once, however many slots hold it), or its own pair
    ``own`` (>= 0: a lost step with ``lost_credit="pair"``). ``marks`` holds the last
    ``stamp`` that counted an entry."""
    if own >= 0:
        shares[own] += by
        marks[own] = stamp
        return
    for j in range(trace_length[row]):
        entry = trace_index[row, j]
        if trace_value[row, j] != 0.0 and marks[entry] != stamp:
            marks[entry] = stamp
            shares[entry] += by


@numba.njit(**_LEAF)
def qlambda_rows(q, learner, shares, shared, state, action, next_state, next_action, reward, terminated, done, lost,
                 active, delta, scratch):  # fmt: skip
    """One pass of the inner loop of the paper's Figure 2 for every active robot on the
    flat table ``q``, with the learner's :class:`~torchrl_stereonav.core.arrays.LearnerArrays`;
    writes ``delta`` (0 where inactive) and returns ``(status, row, entry)``.

    ``state``, ``next_state``: table rows (``run * C + cell``). ``learner.settings``:
    float64 ``[3]``, indexed by :data:`ALPHA`, :data:`GAMMA` and :data:`LAMBDA`;
    ``learner.options``: int64 ``[4]``, indexed by :data:`TRACE_KIND`, :data:`ALPHA_VISITS`
    (0: none), :data:`PAIR_CREDIT` (lost_credit is "pair") and :data:`NUM_ACTIONS`. ``shares``: int64 ``[2, size + 1]``
    scratch of the table's size (row 0 counts, zeros again on return; row 1 marks, its
    last element a call counter); ``shared``: whether robots may share a table (False with
    one robot per run: every entry's count is 1, so the counting is skipped, which changes
    no bit); ``scratch``: int64 ``[2, N]``. Nothing is allocated.
    Per robot::

        a* = argmax_a Q(s', a)
        delta = r + gamma Q(s', a*) - Q(s, a)        (no bootstrap if s' is terminal)
        e(s, a) += 1                                  (accumulating; replacing: e(s, a) = 1;
                                                       replacing_clear: also e(s, b) = 0 for b != a)
        Q += alpha delta e / shares                   (every live trace)
        e = gamma lambda e  if a' is greedy, else e = 0   (a' tied for the max counts as greedy)
        traces cleared when the episode ends (done)

    Robots that share a table take turns, in row order: each computes its TD error from
    the table as the robots before it left it. An entry that several robots update in
    one step moves by each one's step over their number (``shares``): the mean of their
    updates, as a minibatch mean, so that B robots on one aliased cell cannot overshoot
    B times (accumulating traces reach 3.6 with the paper's values, so ``alpha e > 1``
    already for one robot; 16 robots summing such steps diverge). With one robot per
    run ``shares`` is 1: the paper's algorithm. With ``lost_credit="pair"`` a lost
    (undone) step updates only its own pair and leaves the traces as they were, unless
    the episode ends there. With ``alpha_visits = k`` the step size of an entry is
    ``alpha k / (k + n)``, ``n`` its earlier visits. A non-finite TD error or value
    stops the update (status 1, ``entry`` the table entry).
    """
    visits, trace_index, trace_value, trace_length = learner.visits, learner.trace_index, learner.trace_value, \
        learner.trace_length  # fmt: skip
    settings, options = learner.settings, learner.options
    alpha, gamma, lam = settings[ALPHA], settings[GAMMA], settings[LAMBDA]
    kind, alpha_visits = options[TRACE_KIND], options[ALPHA_VISITS]
    pair_credit, num_actions = options[PAIR_CREDIT], options[NUM_ACTIONS]
    n = state.shape[0]
    counts, marks = shares[0], shares[1]
    generation = marks[marks.shape[0] - 1] + 2  # stamps unique to this call, row and pass
    marks[marks.shape[0] - 1] = generation
    own, keep = scratch[0], scratch[1]  # own pair of a lost step (-1: none); 1: the trace decays
    status, failed_row, failed_entry = OK, -1, -1
    for row in range(n):  # the traces take this step's pairs
        delta[row] = 0.0
        own[row], keep[row] = -1, 0
        if not active[row]:
            continue
        visited = state[row] * num_actions + action[row]
        if pair_credit and lost[row]:
            own[row] = visited
        elif not _append(trace_index, trace_value, trace_length, row, state[row], visited, kind, num_actions):
            return TRACE_FULL, row, visited
    if shared:
        for row in range(n):
            if active[row]:
                _share(trace_index, trace_value, trace_length, counts, marks, (generation << 32) + row, row, own[row],
                       np.int64(1))  # fmt: skip (np.int64: a literal compiles _share once more)
    for row in range(n):  # the updates, in turn
        if not active[row]:
            continue
        base = next_state[row] * num_actions
        best = q[base]
        for b in range(1, num_actions):
            best = max(best, q[base + b])
        keep[row] = q[base + next_action[row]] == best and not done[row]
        visited = state[row] * num_actions + action[row]
        value = reward[row] + gamma * (0.0 if terminated[row] else best) - q[visited]
        delta[row] = value
        if not math.isfinite(value):
            status, failed_row, failed_entry = NON_FINITE, row, visited
            break
        if own[row] >= 0:  # a lost step with lost_credit "pair": its own pair only
            q[visited] += _step_size(alpha, alpha_visits, visits, visited) * value / (counts[visited] if shared else 1)
            if not math.isfinite(q[visited]):
                status, failed_row, failed_entry = NON_FINITE, row, visited
                break
        else:
            for j in range(trace_length[row]):
                trace = trace_value[row, j]
                if trace != 0.0:
                    entry = trace_index[row, j]
                    q[entry] += trace * (_step_size(alpha, alpha_visits, visits, entry) * value) / \
                        (counts[entry] if shared else 1)  # fmt: skip
                    if not math.isfinite(q[entry]):
                        status, failed_row, failed_entry = NON_FINITE, row, entry
                        break
            if status != OK:
                break
        if alpha_visits:
            visits[visited] += 1.0
    if shared:  # the scratch counts back to zero
        for row in range(n):
            if active[row]:
                _share(trace_index, trace_value, trace_length, counts, marks, ((generation + 1) << 32) + row, row,
                       own[row], np.int64(-1))  # fmt: skip
    if status != OK:
        return status, failed_row, failed_entry
    for row in range(n):  # decay, or cut after an exploratory action and at an episode end
        if not active[row]:
            continue
        if own[row] >= 0:
            if done[row]:  # a lost step that ends the episode (the step cap) still clears the traces
                trace_length[row] = 0
        elif keep[row]:
            decay = gamma * lam
            for j in range(trace_length[row]):
                trace_value[row, j] *= decay
        else:
            trace_length[row] = 0
    return OK, -1, -1


@numba.njit(**_LEAF)
def clear_cells(trace_index, trace_value, trace_length, first_row, last_row, num_actions, table_rows, count):
    """Zeroes every live trace of robots ``first_row .. last_row - 1`` on the table rows
    ``table_rows[:count]`` (the cells of a split: the experience behind them is spread)."""
    for row in range(first_row, last_row):
        for j in range(trace_length[row]):
            cell_row = trace_index[row, j] // num_actions
            for k in range(count):
                if cell_row == table_rows[k]:
                    trace_value[row, j] = 0.0
                    break


@numba.njit(**_LEAF)
def inherit(q3, run, parent, children, count, clean, forgive_clean, untried, forgive_untried):
    """New cells take their parent's row; an inherited negative value is reset to 0 with
    ``forgive_clean`` for an action that succeeded and never failed in the part
    (``clean[i, a]``), and with ``forgive_untried`` for an action the part has neither
    failed nor succeeded (``untried[i, a]``,
    :func:`torchrl_stereonav.core.statemap.untried_actions`)."""
    num_actions = q3.shape[2]
    # The parent's row is the source: the new cells first, the parent (children[0]) last.
    for i in range(count - 1, -1, -1):
        for a in range(num_actions):
            value = q3[run, parent, a]
            if value < 0 and forgive_clean and clean[i, a]:
                value = 0.0
            if value < 0 and forgive_untried and untried[i, a]:
                value = 0.0
            q3[run, children[i], a] = value


lock_caches(globals())  # this module's kernels' cache files, under a lock (see core/__init__.py)
