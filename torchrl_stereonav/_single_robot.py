"""The one-robot CPU fast path of :class:`~torchrl_stereonav.training.OnlineTrainer`.

The paper's setting is one robot. There, every tensor op on a handful of numbers
costs more (a few microseconds of dispatch) than the arithmetic it does, and a
learning step made of the quantizer lookup, :class:`PaperExploration`,
:class:`WatkinsQLambda` and :class:`SplitTrigger` calls about a hundred of them.
The env already runs one CPU robot on Python floats (``geometry.FLOAT_OPS``);
this module does the same for the rest of the step: the same arithmetic, in the
same order, on Python numbers and on numpy views that share memory with the
modules' tensors (the Q table, the map's table, the experience grids).

It is an implementation detail, not a second algorithm: the env is still
stepped with TorchRL's ``step_and_maybe_reset``, the random draws come from the
env's generator in the same order (one ``torch.rand(11)`` is the same stream as
the tensor path's ``rand(5), rand(5), rand(())``), and
``tests/test_training.py`` checks that Q tables, maps, experience grids, traces,
episode records and replay-buffer contents are bit-identical to the tensor path.
The traces, the loop history and the episode counters live here while
:meth:`SingleRobotLoop.step` runs; :meth:`pull` and :meth:`push` move them from
and back to the modules (and the loop tensordict) around each ``run``, so
checkpoints and the modules' own APIs see the usual state.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:  # pragma: no cover
    from torchrl_stereonav.training import OnlineTrainer

__all__ = ["SingleRobotLoop", "eligible"]

_LOOP_KEYS = ("state_index", "action_value", "ambiguous")


def eligible(trainer: OnlineTrainer) -> bool:
    """True where the fast path gives exactly the tensor path's results."""
    env = trainer.base_env
    return (
        trainer.tabular
        and trainer.observation_transform is None
        and env.batch_size.numel() == 1
        and env.device.type == "cpu"
        and trainer.q.table.dtype == torch.float64
        and trainer.exploration.generator.device.type == "cpu"
    )


class SingleRobotLoop:
    """One learning step of one CPU robot on Python numbers (see the module docstring)."""

    def __init__(self, trainer: OnlineTrainer) -> None:
        self.t = trainer
        env = trainer.base_env
        self.batched = env.batch_size == torch.Size([1])
        shape = env.batch_size
        self.action_tensors = [torch.full(shape, a, dtype=torch.int64) for a in range(env.config.num_actions)]
        rule = trainer.exploration
        # The tensor rule compares float32 draws with greedy_prob in float32.
        self.greedy32 = float(torch.tensor(rule.greedy_prob, dtype=torch.float32))
        trigger = trainer.trigger
        self.patterns = None if trigger.loop_window is None else trigger._patterns.tolist()

    # ------------------------------------------------------------------ views
    def _views(self) -> None:
        """numpy views (shared memory) of the tables the step reads and writes."""
        quantizer = self.t.quantizer
        self.q = self.t.q.table.numpy()
        self.q_flat = self.q.reshape(-1)
        self.cells = quantizer.table.numpy()
        self.fail = quantizer.fail.numpy()
        self.succeed = quantizer.succeed.numpy()
        self.counts = quantizer._counts.numpy()

    def _trace_views(self) -> None:
        learner = self.t.learner
        self.trace_index = learner._index[0].numpy()
        self.trace_value = learner._value[0].numpy()

    # ------------------------------------------------------------------ state in / out
    def pull(self) -> None:
        """Takes the traces, the loop history and the counters from the modules."""
        t = self.t
        self._views()
        learner, trigger, td = t.learner, t.trigger, t._td
        learner._ensure(1, torch.device("cpu"))
        self.trace_length = int(learner._length[0])
        self._trace_views()
        self.visits = None  # alpha_visits counts, fetched on first use
        window = trigger.loop_window
        if window is not None:
            h = trigger.history
            self.history = [-1] * window if h is None or h.shape[0] != 1 else h[0].tolist()
            s = trigger._states
            self.loop_states = (
                [[0, 0]] * window if s is None or s.shape[0] != 1 else s[0].tolist()
            )
        self.episode = [int(t._episode_steps[0]), float(t._episode_return[0]), int(t._episode_lost[0])]
        # The decision at the current state, made by the step before.
        self.cell = int(td.get("state_index"))
        self.row = td.get("action_value").reshape(-1).tolist()
        self.action = int(td.get("action"))
        self.ambiguous = bool(td.get("ambiguous"))
        self.phys = self._phys(td)
        t._td = td.exclude(*_LOOP_KEYS)  # not carried through step_mdp on every step

    def push(self) -> None:
        """Gives the state back to the modules; the loop tensordict gets its keys back."""
        t = self.t
        learner, trigger = t.learner, t.trigger
        learner._length = torch.tensor([self.trace_length], dtype=torch.int64)
        if trigger.loop_window is not None:
            trigger.history = torch.tensor([self.history], dtype=torch.int64)
            if trigger.loop_as_failure:
                trigger._states = torch.tensor([self.loop_states], dtype=torch.int64)
        steps, ret, lost = self.episode
        t._episode_steps = torch.tensor([steps], dtype=torch.int64)
        t._episode_return = torch.tensor([ret], dtype=torch.float64)
        t._episode_lost = torch.tensor([lost], dtype=torch.int64)
        t._td.set("action", self.action_tensors[self.action].clone())
        t._td = self._with_loop_keys(t._td, self.cell, self.row, self.ambiguous)

    def _with_loop_keys(self, td, cell, row, ambiguous):
        shape = td.batch_size
        td.set("state_index", torch.full(shape, cell, dtype=torch.int64))
        td.set("action_value", torch.tensor(row, dtype=torch.float64).reshape(*shape, -1))
        td.set("ambiguous", torch.full(shape, ambiguous, dtype=torch.bool))
        return td

    def _phys(self, td) -> list[int]:
        phys = td.get("physical_state").tolist()
        return phys[0] if self.batched else phys

    # ------------------------------------------------------------------ pieces
    def _grid_row(self, d: int) -> int:
        """:meth:`HybridStateQuantizer.grid_index`'s row of a ``d'`` (clamped to the grid)."""
        quantizer = self.t.quantizer
        return min(max(d - quantizer.d_low, 0), quantizer.d_high - quantizer.d_low)

    def lookup(self, x: int, d: int) -> int:
        width = self.t.quantizer.image_width
        if not 0 <= x < width:
            raise ValueError(f"x_left must lie in [0, {width - 1}], got {x}")
        return int(self.cells[x, self._grid_row(d)])

    def choose(self, row: list[float]) -> tuple[int, bool]:
        """:meth:`PaperExploration.forward` for one row of action values."""
        rule = self.t.exploration
        n = len(row)
        allowed = [v >= 0 for v in row]
        ambiguous = not any(allowed)
        if ambiguous:
            allowed = [True] * n
        best = max(row) if ambiguous else max(v for v in row if v >= 0)
        explore_draws = rule.greedy_prob < 1.0
        draws = torch.rand(2 * n + 1 if explore_draws else n, generator=rule.generator).tolist()
        # argmax over where(candidate, score, -1.0): the first largest score of a candidate.
        action, top = 0, -1.0
        for i in range(n):
            if row[i] == best and allowed[i] and draws[i] > top:
                action, top = i, draws[i]
        if explore_draws and draws[2 * n] >= self.greedy32:
            other, top = -1, -1.0
            for i in range(n):
                if allowed[i] and i != action and draws[n + i] > top:
                    other, top = i, draws[n + i]
            if other >= 0:
                action = other
        if ambiguous and rule.ambiguous == "random":
            action = max(range(n), key=draws.__getitem__)  # the first largest, as argmax
        return action, ambiguous

    def learn(self, cell, action, reward, terminated, done, next_cell, next_action) -> None:
        """:meth:`WatkinsQLambda._update_table` for one robot."""
        learner, q, flat = self.t.learner, self.q, self.q_flat
        next_row = q[next_cell].tolist()
        best = max(next_row)
        greedy = next_row[next_action] == best
        target = reward + (0.0 if terminated else learner.gamma * best)
        visited = cell * q.shape[1] + action
        delta = target - float(flat[visited])
        n = self.trace_length
        if n == self.trace_index.shape[0]:  # grow as the tensor path does
            learner._index = torch.cat((learner._index, torch.zeros_like(learner._index)), dim=1)
            learner._value = torch.cat((learner._value, torch.zeros_like(learner._value)), dim=1)
            self._trace_views()
        index, value = self.trace_index, self.trace_value
        if learner.trace == "replacing":
            value[:n][index[:n] == visited] = 0.0
        index[n] = visited
        value[n] = 1.0
        n += 1
        # np.add.at adds repeated entries one after the other, in order, as index_add_ does.
        if learner.alpha_visits is None:
            np.add.at(flat, index[:n], value[:n] * (learner.alpha * delta))
        else:
            visits = self.visits
            if visits is None or visits.shape[0] != flat.shape[0]:
                visits = self.visits = learner.visit_counts().numpy()  # grown after a split
            k = learner.alpha_visits
            alphas = (learner.alpha * k) / (k + visits[index[:n]])
            np.add.at(flat, index[:n], value[:n] * (alphas * delta))
            visits[visited] += 1.0
        value[:n] *= learner.gamma * learner.lam
        self.trace_length = n if greedy and not done else 0

    def observe(self, phys, cell, action, failed, done, ambiguous) -> bool:
        """:meth:`SplitTrigger.observe` for one robot: whether ``cell`` is to be split."""
        trigger = self.t.trigger
        self._record(phys, action, failed)
        split = False
        if trigger.split_ambiguous and ambiguous:
            trigger.ambiguous_triggers += 1
            split = True
        if self.patterns is not None:
            history = self.history
            history.pop(0)
            history.append(action)
            looping = history == self.patterns[0] or history == self.patterns[1]
            if trigger.loop_as_failure:
                self.loop_states.pop(0)
                self.loop_states.append(list(phys))
                if looping:
                    for state, a in zip(self.loop_states, history):
                        self._record(state, a, True)
            if looping:
                trigger.loop_triggers += 1
                split = True
            if looping or done:
                self.history = [-1] * trigger.loop_window
        return split

    def _record(self, phys, action, failed) -> None:
        x, d = phys[0], self._grid_row(phys[1])
        fail, succeed = self.fail, self.succeed
        had_fail, had_succeed = fail[action, x, d], succeed[action, x, d]
        if failed and not had_fail:
            fail[action, x, d] = True
            self.counts[self.cells[x, d], action, 0] += 1
        elif not failed and not had_succeed:
            succeed[action, x, d] = True
            self.counts[self.cells[x, d], action, 1] += 1
        else:
            return
        if not (had_fail or had_succeed):
            self.counts[self.cells[x, d], action, 2] += 1

    def split(self, cell: int) -> None:
        f, s, u = self.counts[cell].T  # HybridStateQuantizer.may_split, on the counts' view
        if not ((f > 0) & (s > 0) & (u >= 2)).any():
            return
        results = self.t.trigger.split(torch.tensor([cell]), clear_traces=False)
        if results:
            self._views()  # the grown Q table is a new tensor
            touched = [c for result in results for c in result.children]
            on_cells = np.isin(self.trace_index // self.q.shape[1], touched)
            self.trace_value[on_cells] = 0.0

    # ------------------------------------------------------------------ the step
    def step(self) -> bool | None:
        """One learning step: None while the episode goes on, else whether it ended caught."""
        t = self.t
        td = t._td
        td.set("action", self.action_tensors[self.action])
        transition, td_next = t.base_env.step_and_maybe_reset(td)
        nxt = transition.get("next")
        phys_next = self._phys(nxt)
        reward = nxt.get("reward").item()
        terminated = nxt.get("terminated").item()
        done = nxt.get("done").item()
        lost = nxt.get("lost").item()
        next_cell = self.lookup(*phys_next)
        start = self._phys(td_next) if done else phys_next
        start_cell = self.lookup(*start) if done else next_cell
        start_row = self.q[start_cell].tolist()
        next_action, next_ambiguous = self.choose(start_row)
        cell, action = self.cell, self.action
        self.learn(cell, action, reward, terminated, done, next_cell, next_action)
        if t.trigger is not None and self.observe(self.phys, cell, action, reward < 0, done, self.ambiguous):
            self.split(cell)
            start_cell = self.lookup(*start)
        if t.replay_buffer is not None:
            self._with_loop_keys(transition, cell, self.row, self.ambiguous)
            transition.set(("next", "state_index"), torch.full(nxt.batch_size, next_cell, dtype=torch.int64))
            transition.set(("next", "action"), self.action_tensors[next_action])
            t.replay_buffer.extend(transition.reshape(-1))
        t.frames += 1
        episode = self.episode
        episode[0] += 1
        episode[1] += reward
        episode[2] += int(lost)
        self.cell, self.row, self.action, self.ambiguous, self.phys = (
            start_cell, start_row, next_action, next_ambiguous, start
        )
        t._td = td_next
        return terminated if done else None

    def finish_episode(self) -> tuple[int, float, int]:
        steps, ret, lost = self.episode
        self.episode = [0, 0.0, 0]
        return steps, ret, lost

