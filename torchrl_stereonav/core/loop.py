"""The fused training loop and the greedy tests: the kernels of one step, in a loop.

:func:`train_chunk` runs up to ``K`` steps of R runs of B robots: env step and
reset, map lookup, the paper's action rule, Watkins Q(lambda) and the split
trigger with its splits, in the order of one step of the TorchRL pipeline
(``TransformedEnv(StereoNavEnv, HybridStateQuantizer)`` +
``TensorDictSequential(TabularQ, PaperExploration)`` + ``WatkinsQLambda.update`` +
``SplitTrigger``, see :class:`~torchrl_stereonav.training.OnlineTrainer`), calling
the same kernels. The state it steps lives in the components' own arrays (NumPy
views of their tensors), so after a chunk every component holds what it would hold
after as many pipeline steps.

:func:`greedy_tests` runs the greedy tests of every run from every start.
"""

from __future__ import annotations

import numba
import numpy as np

from torchrl_stereonav.core import lock_caches, physics, statemap, tabular
from torchrl_stereonav.core.arrays import (
    Buffers, EnvArrays, ExploreArrays, LearnerArrays, MapArrays, Pending, Progress, TableArrays, TriggerArrays,
)  # fmt: skip

__all__ = ["RECORD_FIELDS", "TRANSITION_FIELDS", "count_step", "greedy_tests", "train_chunk"]

_KERNEL = dict(cache=True, error_model="numpy")
_LEAF = dict(_KERNEL, _nrt=False)  # allocates nothing: no reference counting on its calls

RECORD_FIELDS = ("run", "episode", "frame", "steps", "return", "lost", "caught", "num_cells", "splits")
"""The columns of :func:`train_chunk`'s episode records (float64; the ints are exact)."""
TRANSITION_FIELDS = ("run", "x_left", "pseudo_disparity", "state_index", "action", "ambiguous", "next_x_left",
                     "next_pseudo_disparity", "next_state_index", "reward", "terminated", "truncated", "lost")  # fmt: skip
"""The columns of :func:`train_chunk`'s transitions (float64; the ints are exact)."""

STOPPED_DONE, STOPPED_CHUNK, STOPPED_RECORDS = 0, 1, 2
FAILED_START, FAILED_VALUE, FAILED_TRACE = 3, 4, 5


@numba.njit(**_KERNEL)
def split_and_follow(grid, table, learner, trigger, robots, run, cell, cuts, children, clean, untried):
    """One trigger key: the split of ``cell`` of ``run`` in the maps ``grid``
    (:func:`statemap.split_pair`, counted in ``trigger``) and what the table and the
    learner's traces do about it: the new cells inherit their parent's values
    (:func:`tabular.inherit`, forgiving what ``table.forgive_clean`` / ``table.forgive_untried``
    say), and every trace of the run's ``robots`` robots on the split cells is cleared
    (:func:`tabular.clear_cells`). ``children``, ``clean`` and ``untried`` are scratch of
    ``[max_cells]`` and ``[max_cells, A]``. Returns the number of parts of the key's split
    (0: refused). The one way a split is followed: :func:`train_chunk` calls it, and so does
    :meth:`~torchrl_stereonav.statemap.SplitTrigger.split`."""
    n = statemap.split_pair(grid, trigger, run, cell, cuts, children, clean)
    if n > 1:
        if table.forgive_untried:
            statemap.untried_actions(grid.counts, run, children, n, untried)
        tabular.inherit(table.values, run, cell, children, n, clean, table.forgive_clean, untried,
                        table.forgive_untried)  # fmt: skip
        tabular.clear_cells(learner.trace_index, learner.trace_value, learner.trace_length, run * robots,
                            (run + 1) * robots, grid.counts.shape[2], children[:n] + run * grid.boxes.shape[1], n)  # fmt: skip
    return n


@numba.njit(**_LEAF)
def count_step(robots, active, reward, lost, done, terminated, cells, tcounters, progress, records, written):
    """The episode bookkeeping of one step of the runs where ``active``, in ``progress``
    (:class:`~torchrl_stereonav.core.arrays.Progress`): frames, each robot's steps, return
    and lost steps, and one record per finished episode, in row order, to ``records`` from
    row ``written`` (:data:`RECORD_FIELDS`; ``cells`` and ``tcounters``: the maps' cell
    counts and the trigger's counters). Returns the rows written."""
    frames, episodes = progress.frames, progress.episodes
    episode_steps, episode_return, episode_lost = progress.episode_steps, progress.episode_return, progress.episode_lost
    for run in range(active.shape[0]):
        if active[run]:
            frames[run] += robots
    for row in range(reward.shape[0]):
        run = row // robots
        if not active[run]:
            continue
        episode_steps[row] += 1
        episode_return[row] += reward[row]
        episode_lost[row] += lost[row]
        if done[row]:
            episodes[run] += 1
            out = records[written]
            out[0], out[1], out[2], out[3] = run, episodes[run], frames[run], episode_steps[row]
            out[4], out[5], out[6] = episode_return[row], episode_lost[row], terminated[row]
            out[7], out[8] = cells[run], tcounters[run, statemap.SPLITS]
            written += 1
            episode_steps[row], episode_return[row], episode_lost[row] = 0, 0.0, 0
    return written


def train_chunk(env, grid, table, explore, learner, shares, trigger, pending, progress, buffers, cuts, count_frames,
                robots, max_steps, first_run, last_run):  # fmt: skip
    """Up to ``max_steps`` steps of every run of ``first_run .. last_run - 1`` that has not
    reached its ``goal``: :func:`_train_chunk`, the kernel, on the named tuples' fields.

    numba types a plain tuple of arrays through its C fast path and a named tuple field by
    field in Python, so the tuples cross into the kernel plain, to be named again inside
    it: a call took 25.5 us with the named tuples, 12.7 us with every array an argument
    of its own (one step of one robot, this 2-core CPU).
    """
    return _train_chunk(tuple(env), tuple(grid), tuple(table), tuple(explore), tuple(learner), shares, tuple(trigger),
                        tuple(pending), tuple(progress), tuple(buffers), cuts, count_frames, robots, max_steps,
                        first_run, last_run)  # fmt: skip


@numba.njit(nogil=True, **_KERNEL)  # nogil: groups of runs step in threads (OnlineTrainer)
def _train_chunk(env, grid, table, explore, learner, shares, trigger, pending, progress, buffers, cuts, count_frames,
                 robots, max_steps, first_run, last_run):  # fmt: skip
    """:func:`train_chunk`'s kernel: each state argument the plain tuple of a named tuple's
    fields, named again here.

    The state is the components' named tuples (:mod:`torchrl_stereonav.core.arrays`):
    ``env`` (:class:`~torchrl_stereonav.core.arrays.EnvArrays`), ``grid`` (the maps),
    ``table``, ``explore``, ``learner`` (with ``shares``, its scratch: one per caller),
    ``trigger``, ``pending`` (the step each robot is about to take), ``progress`` (the
    episode bookkeeping and each run's ``goal``) and ``buffers`` (records, transitions);
    ``robots`` per run.

    Only those runs' rows (robots ``first_run * robots .. last_run * robots - 1``) and
    per-run entries are read or written, besides the scratch ``shares``:
    calls on disjoint groups of runs may run at the same time (the kernel releases the
    GIL), and runs never interact, so the groups give what one call on all runs gives.

    ``cuts``: None for a count-based run (``split_visits``: every split halves), True
    otherwise; the halving variant compiles without the list cuts (:func:`statemap.split_cell`).
    numba prunes on a top-level None, so it is not in a tuple.

    ``progress.goal`` int64 ``[R]``: the episode count (or, with ``count_frames``, the frame
    count) each run works towards; a run that has reached it stands still (no step,
    no update, no draw). Finished episodes are written to ``buffers.records`` (``[cap, 9]``,
    :data:`RECORD_FIELDS`); the chunk stops early rather than overflow it. With
    ``buffers.transitions`` of ``[cap, 13]`` rows (``[0, 13]``: none) every transition is
    written there (:data:`TRANSITION_FIELDS`).

    Returns ``(steps, records, transitions, reason, info)``: the steps taken, the rows
    written, why it stopped (0 every run at its goal, 1 ``max_steps``, 2 the records
    buffer) or failed (3 no valid start: ``info`` the status; 4 a non-finite value:
    ``info`` the table entry; 5 a full trace).
    """
    env, grid, table, explore = EnvArrays(*env), MapArrays(*grid), TableArrays(*table), ExploreArrays(*explore)
    learner, trigger, pending = LearnerArrays(*learner), TriggerArrays(*trigger), Pending(*pending)
    progress, buffers = Progress(*progress), Buffers(*buffers)
    params, motion, pose, target, start, env_steps = env.params, env.motion, env.pose, env.target, env.start, env.steps
    env_keys, env_counters = env.keys, env.counters
    q, q3, d_low = table.flat, table.values, grid.d_low
    frames, episodes, goal = progress.frames, progress.episodes, progress.goal
    records, transitions = buffers.records, buffers.transitions
    pending_physical, pending_cell, pending_action = pending.physical, pending.cell, pending.action
    pending_ambiguous, pending_lost, pending_values = pending.ambiguous, pending.lost, pending.values
    runs = env_keys.shape[0]
    n = pose.shape[0]
    lo, hi = first_run * robots, last_run * robots  # the group's rows
    num_actions = motion.shape[0]
    max_cells = grid.boxes.shape[1]
    store = transitions.shape[0] > 0
    active = np.empty(runs, dtype=np.bool_)
    # Where each robot acts in this step (the pending state) and where it lands.
    physical = np.empty((n, 2), dtype=np.int64)
    cell = np.empty(n, dtype=np.int64)
    action = np.empty(n, dtype=np.int64)
    ambiguous = np.empty(n, dtype=np.bool_)
    next_physical = np.empty((n, 2), dtype=np.int64)
    next_cell = np.empty(n, dtype=np.int64)
    reward = np.zeros(n, dtype=np.float64)
    lost = np.zeros(n, dtype=np.bool_)
    terminated = np.zeros(n, dtype=np.bool_)
    done = np.zeros(n, dtype=np.bool_)
    column_values = np.empty((n, 3), dtype=np.int64)
    disparity = np.empty(n, dtype=np.float32)
    edges = np.empty((n, 5), dtype=np.float64)
    stepping = np.zeros(n, dtype=np.bool_)
    table_row = np.empty(n, dtype=np.int64)
    next_table_row = np.empty(n, dtype=np.int64)
    deltas = np.empty(n, dtype=np.float64)
    scratch = np.empty((2, n), dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    children = np.empty(max_cells, dtype=np.int64)
    clean = np.empty((max_cells, num_actions), dtype=np.bool_)
    untried = np.zeros((max_cells, num_actions), dtype=np.bool_)
    failed = np.zeros(n, dtype=np.bool_)
    active[:] = False
    # np.int64 / np.bool_ rather than literals below: a literal argument compiles its callee once
    # more (count_step, choose, first_best, step_row, observe_row), seconds of a cold start.
    written, stored = np.int64(0), np.int64(0)
    random_ambiguous = np.bool_(True)
    for step in range(max_steps):
        any_active = False
        for r in range(first_run, last_run):
            active[r] = (frames[r] if count_frames else episodes[r]) < goal[r]
            any_active |= active[r]
        if not any_active:
            return step, written, stored, STOPPED_DONE, 0
        if written + hi - lo > records.shape[0] or (store and stored + hi - lo > transitions.shape[0]):
            return step, written, stored, STOPPED_RECORDS, 0
        for row in range(lo, hi):
            physical[row, 0], physical[row, 1] = pending_physical[row, 0], pending_physical[row, 1]
            cell[row], action[row], ambiguous[row] = pending_cell[row], pending_action[row], pending_ambiguous[row]
        # 1. The env steps the pending actions; the next cells are looked up in the map as
        #    it is before this step's splits.
        for row in range(lo, hi):
            run = row // robots
            if not active[run]:
                continue
            step_reward, lost[row], terminated[row], truncated = physics.step_row(
                params, motion, pose, target, env_steps, row, action[row], next_physical, column_values, disparity,
                edges)  # fmt: skip
            reward[row] = np.float32(step_reward)  # the env's reward entry is float32
            done[row] = terminated[row] or truncated
            next_cell[row] = statemap.lookup(grid.table, run, next_physical[row, 0], next_physical[row, 1], d_low)
            if store:
                t = transitions[stored]
                t[0], t[1], t[2], t[3], t[4], t[5] = run, physical[row, 0], physical[row, 1], cell[row], action[row], \
                    ambiguous[row]  # fmt: skip
                t[6], t[7], t[8] = next_physical[row, 0], next_physical[row, 1], next_cell[row]
                t[9], t[10], t[11], t[12] = reward[row], terminated[row], truncated, lost[row]
                stored += 1
        # 2. Robots whose episode ended restart (TorchRL's step_and_maybe_reset).
        for row in range(lo, hi):
            run = row // robots
            if active[run] and done[row]:
                env_counters[run], status = physics.reset_row(params, env_keys[run], env_counters[run], row, pose,
                                                              target, start, env_steps)  # fmt: skip
                if status != 0:
                    return step, written, stored, FAILED_START, status
        # 3. The policy acts at the new observations (table values before this step's update).
        for row in range(lo, hi):
            run = row // robots
            if not active[run]:
                continue
            if done[row]:
                physics.observe_row(params, pose, target, row, pending_physical, column_values, disparity, edges)
                pending_cell[row] = statemap.lookup(grid.table, run, pending_physical[row, 0], pending_physical[row, 1],
                                                    d_low)  # fmt: skip
                pending_lost[row] = False
            else:
                pending_physical[row, 0], pending_physical[row, 1] = next_physical[row, 0], next_physical[row, 1]
                pending_cell[row] = next_cell[row]
                pending_lost[row] = lost[row]
            for a in range(num_actions):
                pending_values[row, a] = q3[run, pending_cell[row], a]
            pending_action[row], pending_ambiguous[row], explore.counters[run] = tabular.choose(
                pending_values, row, explore.keys[run], explore.counters[run], explore.greedy_prob, random_ambiguous)
        # 4. Watkins Q(lambda), the robots of a run in turn.
        for row in range(lo, hi):
            run = row // robots
            stepping[row] = active[run]
            table_row[row] = run * max_cells + cell[row]
            next_table_row[row] = run * max_cells + next_cell[row]
        status, entry_row, entry = tabular.qlambda_rows(
            q, learner, shares, robots > 1, table_row, action, next_table_row, pending_action, reward, terminated, done,
            lost, stepping, deltas, scratch)  # fmt: skip
        if status == tabular.NON_FINITE:
            return step, written, stored, FAILED_VALUE, entry
        if status == tabular.TRACE_FULL:
            return step, written, stored, FAILED_TRACE, entry_row
        # 5. The trigger records the step (fail/succeed lists, loops) and splits.
        for row in range(lo, hi):
            failed[row] = reward[row] < 0
        count = statemap.observe_rows(grid, trigger, robots, physical, cell, action, failed, done, ambiguous, stepping,
                                      keys)  # sorted by (run, cell)  # fmt: skip
        split = False
        for k in range(count):
            key = keys[k]
            run, parent = key // max_cells, key % max_cells
            if not (cuts is None or statemap.may_split(grid.counts, run, parent)):
                # Nothing to cut (split_cell would say so too): a leaf check, since calling
                # split_and_follow costs a reference count per array, ~2 us per trigger.
                continue
            split |= split_and_follow(grid, table, learner, trigger, robots, run, parent, cuts, children, clean,
                                      untried) > 1  # fmt: skip
        if split:  # the pending states' cells in the new maps
            for row in range(lo, hi):
                run = row // robots
                pending_cell[row] = statemap.lookup(grid.table, run, pending_physical[row, 0], pending_physical[row, 1],
                                                    d_low)  # fmt: skip
        # 6. Episode bookkeeping: one record per finished episode, in row order.
        written = count_step(robots, active, reward, lost, done, terminated, grid.cells, trigger.counters, progress,
                             records, written)  # fmt: skip
    return max_steps, written, stored, STOPPED_CHUNK, 0


@numba.njit(**_KERNEL)
def greedy_tests(params, motion, start_pose, start_target, d_low, table, q3, test_keys, random_ties, max_steps,
                 steps, actions, lost):  # fmt: skip
    """The greedy tests (the paper's epsilon = 1) of every run from every start.

    Each test steps the env's physics from its start until the catch or ``max_steps``:
    the map lookup, the best allowed action (the least bad one in an ambiguous state),
    no learning, no splits. Ties go to the lowest action, or with ``random_ties`` to a
    uniform draw from run ``r``'s test stream ``test_keys[r]`` at counter
    ``(t * S + start) * DRAWS_PER_DECISION`` for step ``t`` of start ``start`` of ``S``:
    where a rollout of :class:`~torchrl_stereonav.tabular.PaperExploration` over all
    starts at once reads it, so both give the same tests.
    Writes ``steps [R, S]`` (-1: not caught), and ``actions``, ``lost`` ``[R, S, max_steps]``
    (-1 / False after a catch).
    """
    runs, starts = table.shape[0], start_pose.shape[0]
    num_actions = motion.shape[0]
    pose = np.empty((1, 5), dtype=np.float64)
    target = np.empty((1, 2), dtype=np.float64)
    env_steps = np.zeros(1, dtype=np.int64)
    physical = np.empty((1, 2), dtype=np.int64)
    column_values = np.empty((1, 3), dtype=np.int64)
    disparity = np.empty(1, dtype=np.float32)
    edges = np.empty((1, 5), dtype=np.float64)
    values = np.empty((1, num_actions), dtype=np.float64)
    zero, least_bad = np.int64(0), np.bool_(False)  # (not literals: each would compile a callee once more)
    for run in range(runs):
        for i in range(starts):
            pose[0, 0], pose[0, 1], pose[0, 2] = start_pose[i, 0], start_pose[i, 1], start_pose[i, 2]
            pose[0, 3], pose[0, 4] = physics.direction(start_pose[i, 2])
            target[0, 0], target[0, 1] = start_target[i, 0], start_target[i, 1]
            env_steps[0] = 0
            steps[run, i] = -1
            for t in range(max_steps):
                actions[run, i, t], lost[run, i, t] = -1, False
            physics.observe_row(params, pose, target, zero, physical, column_values, disparity, edges)
            for t in range(max_steps):
                cell = statemap.lookup(table, run, physical[0, 0], physical[0, 1], d_low)
                for a in range(num_actions):
                    values[0, a] = q3[run, cell, a]
                if random_ties:
                    action, _, _ = tabular.choose(values, zero, test_keys[run], (t * starts + i) *
                                                  tabular.DRAWS_PER_DECISION, 1.0, least_bad)  # fmt: skip
                else:
                    action, _ = tabular.first_best(values, zero)
                _, lost[run, i, t], caught, _ = physics.step_row(params, motion, pose, target, env_steps, zero, action,
                                                                 physical, column_values, disparity, edges)  # fmt: skip
                actions[run, i, t] = action
                if caught:
                    steps[run, i] = t + 1
                    break


lock_caches(globals())  # this module's kernels' cache files, under a lock (see core/__init__.py)
