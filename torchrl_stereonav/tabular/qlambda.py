"""Watkins' Q(lambda), exactly the paper's Figure 2, for a table or a network."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_stereonav._checks import check_tensor
from torchrl_stereonav.config import LOST_CREDITS, PAPER, TRACES
from torchrl_stereonav.tabular.q_table import TabularQ

__all__ = ["WatkinsQLambda"]

_TRACES = TRACES


class WatkinsQLambda:
    """Online Watkins Q(lambda) over TorchRL transition tensordicts.

    One call of :meth:`update` is one pass of the inner loop of the paper's
    Figure 2 for every robot of the batch::

        a* = argmax_a Q(s', a)
        delta = r + gamma Q(s', a*) - Q(s, a)        (no bootstrap if s' is terminal)
        e(s, a) += 1                                  (accumulating; replacing: e(s, a) = 1)
                                                      (replacing_clear: also e(s, b) = 0 for b != a)
        Q += alpha delta e                            (every live trace)
        e = gamma lambda e  if a' is greedy, else e = 0   (a' tied for the max counts as greedy)
        traces cleared when the episode ends (done)

    ``a'`` is the action the behaviour policy already chose at ``s'``: Watkins'
    variant cuts the traces after an exploratory action, which is what makes it
    Q(lambda) and not Peng's or "naive" Q(lambda) (TorchRL's ``DQNLoss`` with a
    TD(lambda) estimator is the latter).

    Input keys (TorchRL's, plus the next action): ``state_index`` (or the Q
    network's inputs), ``action``, and under ``"next"``: ``reward``,
    ``terminated``, ``done``, the next state, and ``action`` = ``a'``.

    Why a learner and not a :class:`~torchrl.objectives.LossModule`: a tabular
    Q(lambda) step is not the gradient of a loss (the traces are per-step state
    that scale each update), and TorchRL's optimiser loop would add nothing.
    The learner still consumes plain transition tensordicts, so it learns online
    from env rollouts and replays recorded ones from a replay buffer.

    Batches: ``B`` robots share one table, each with its own traces. All ``B``
    TD errors of a step are computed from the table as it was before the step
    and their updates are summed (applied together); with ``B = 1`` this is the
    paper's algorithm. Runs: with a table of R runs (``TabularQ(runs=R)``) the
    transitions are ``[R, B]`` and run ``r``'s robots update only run ``r``'s
    table, so a run learns exactly what it learns alone. A ``"_step"`` entry
    (TorchRL's partial steps) leaves its False rows out: no update, traces kept.

    Splits: the learner follows the map (:class:`~torchrl_stereonav.statemap.SplitFollower`):
    every trace on a split cell's rows is cleared (the experience behind them is
    now spread over several cells); visit counts of new cells start at 0.

    Tables: traces are kept sparse, as (cell, action) entries per robot, so an
    update costs time proportional to the live traces, not to
    ``|cells| x |actions|``. Networks (any module writing ``action_value``):
    semi-gradient Watkins Q(lambda) with one trace per parameter and robot,
    ``e = gamma lambda e + grad Q(s, a)``, ``theta += alpha delta e``.

    Args:
        q_module: a :class:`TabularQ` or a network module with the same out key.

    Keyword Args:
        alpha: step size in ``(0, 1]`` (paper: 0.6).
        gamma: discount in ``[0, 1]`` (paper: 0.9).
        lam: trace decay lambda in ``[0, 1]`` (paper: 0.8).
        trace: ``"accumulating"`` (the paper), ``"replacing"`` or ``"replacing_clear"``
            (Singh and Sutton 1996: replacing traces that also clear the traces of the
            other actions of the visited cell). Why the last: a robot that stays in one
            aliased cell for many steps would otherwise keep several of that cell's
            actions on the trace, each taking a share of every later TD error, and an
            accumulating trace on a self-looping cell grows to ``1 / (1 - gamma lambda)``
            (3.6 with the paper's values), so ``alpha e > 1``: the overshoot behind the
            oscillating values the paper warns of.
        lost_credit: ``"traces"`` (the paper's Figure 2) or ``"pair"`` (tables only; an
            experiment, not the paper). A step that loses the target is undone: the
            robot is where it was and nothing earlier in the episode led to the loss
            but the undone action itself. With ``"pair"`` such a step's TD error
            updates only that (cell, action) pair (with its step size), and the traces
            are left exactly as they were (not appended to, decayed or cut), as if the
            undone step had not happened but for its own lesson. With ``"traces"``
            the -1000 also flows back along every live trace and turns good earlier
            actions negative, which the paper's rule then avoids.
        alpha_visits: ``None`` (the paper: a constant step size) or an int ``k >= 1``
            (tables only; an experiment, not the paper): the step size of a pair
            ``(s, a)`` is ``alpha * k / (k + n(s, a))``, ``n`` the number of earlier
            updates in which it was the visited pair. A constant step size never
            lets the values of aliased cells settle; this one does (the
            Robbins-Monro conditions). Cells created by a split start at ``n = 0``.

    Examples:
        >>> from tensordict import TensorDict
        >>> q = TabularQ(2, 2)
        >>> learner = WatkinsQLambda(q, alpha=0.5, gamma=0.9, lam=0.8)
        >>> step = TensorDict({"state_index": torch.tensor([0]), "action": torch.tensor([1]),
        ...     "next": {"state_index": torch.tensor([1]), "action": torch.tensor([0]),
        ...              "reward": torch.tensor([[10.0]]), "terminated": torch.tensor([[True]]),
        ...              "done": torch.tensor([[True]])}}, [1])
        >>> learner.update(step).tolist()                   # delta = 10 - 0
        [10.0]
        >>> q.table.tolist()                                # Q(0, 1) += 0.5 * 10
        [[0.0, 5.0], [0.0, 0.0]]
    """

    def __init__(
        self,
        q_module: nn.Module,
        *,
        alpha: float = PAPER.alpha,
        gamma: float = PAPER.gamma,
        lam: float = PAPER.lam,
        trace: str = PAPER.trace,
        alpha_visits: int | None = None,
        lost_credit: str = PAPER.lost_credit,
        state_key: str = "state_index",
        value_key: str = "action_value",
    ) -> None:
        if not isinstance(alpha, (int, float)) or not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must lie in (0, 1], got {alpha!r}")
        if not isinstance(gamma, (int, float)) or not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma!r}")
        if not isinstance(lam, (int, float)) or not 0.0 <= lam <= 1.0:
            raise ValueError(f"lam must lie in [0, 1], got {lam!r}")
        if trace not in _TRACES:
            raise ValueError(f"trace must be one of {_TRACES}, got {trace!r}")
        if alpha_visits is not None and (isinstance(alpha_visits, bool) or not isinstance(alpha_visits, int)
                                         or alpha_visits < 1):  # fmt: skip
            raise ValueError(f"alpha_visits must be None or an int >= 1, got {alpha_visits!r}")
        if alpha_visits is not None and not isinstance(q_module, TabularQ):
            raise ValueError("alpha_visits counts visits of table entries; it needs a TabularQ")
        if trace != "accumulating" and not isinstance(q_module, TabularQ):
            raise ValueError(f"trace={trace!r} replaces table entries' traces; a network learner accumulates "
                             "gradients (trace='accumulating')")  # fmt: skip
        if lost_credit not in LOST_CREDITS:
            raise ValueError(f"lost_credit must be one of {LOST_CREDITS}, got {lost_credit!r}")
        if lost_credit != "traces" and not isinstance(q_module, TabularQ):
            raise ValueError("lost_credit='pair' updates one table entry; it needs a TabularQ")
        self.lost_credit = lost_credit
        self.alpha_visits = alpha_visits
        self._visits: torch.Tensor | None = None  # [num_cells * A] update counts
        self.q = q_module
        self.alpha, self.gamma, self.lam, self.trace = float(alpha), float(gamma), float(lam), trace
        self.state_key, self.value_key = state_key, value_key
        self.tabular = isinstance(q_module, TabularQ)
        self._robots = 0
        self._index = self._value = self._length = None  # sparse table traces
        self._slots = self._rows = torch.zeros(0, dtype=torch.int64)  # cached aranges of _append
        self._param_traces: list[list[torch.Tensor]] | None = None  # network traces

    # ------------------------------------------------------------------ traces
    def _ensure(self, robots: int, device: torch.device) -> None:
        if robots == self._robots:
            return
        self._robots = robots
        if self.tabular:
            dtype = self.q.table.dtype
            self._index = torch.zeros(robots, 16, dtype=torch.int64, device=device)
            self._value = torch.zeros(robots, 16, dtype=dtype, device=device)
            self._length = torch.zeros(robots, dtype=torch.int64, device=device)
        else:
            self._param_traces = [
                [torch.zeros_like(p) for p in self.q.parameters()] for _ in range(robots)
            ]

    def reset_traces(self, robots: torch.Tensor | None = None) -> None:
        """Clears the traces of all robots, or of the robots where ``robots`` (bool [B]) is True."""
        if self._robots == 0:
            return
        if self.tabular:  # a cleared trace's slots hold 0 (see _update_table)
            if robots is None:
                self._length = torch.zeros_like(self._length)
                self._value.zero_()
            else:
                robots = robots.to(self._length.device)
                self._length = torch.where(robots, 0, self._length)
                self._value = torch.where(robots.unsqueeze(-1), 0.0, self._value)
        else:
            for b, traces in enumerate(self._param_traces):
                if robots is None or bool(robots[b]):
                    for t in traces:
                        t.zero_()

    def follow_split(self, results) -> None:
        """Zeroes every trace on the rows of the split cells (all runs' splits of a step)."""
        if not self.tabular or self._robots == 0 or not results:
            return
        rows = [result.run * self.q.max_cells + cell for result in results for cell in result.children]
        n = int(self._length.max())
        num_actions, device = self.q.num_actions, self._index.device
        index = self._index[:, :n]
        rows = torch.tensor(rows, device=device)
        table_rows = self.q.table.numel() // num_actions
        if index.numel() >= table_rows:  # many slots (B = 4096): a mask of entries, read at them
            split = torch.zeros(table_rows * num_actions, dtype=torch.bool, device=device)
            split[(rows.unsqueeze(-1) * num_actions + torch.arange(num_actions, device=device)).reshape(-1)] = True
            on_cells = split[index]
        else:  # many runs (R = 64): a mask of rows (cells), read at the slots' rows (entry // A)
            split = torch.zeros(table_rows, dtype=torch.bool, device=device)
            split[rows] = True
            on_cells = split[index.div(num_actions, rounding_mode="floor")]
        self._value[:, :n].masked_fill_(on_cells, 0.0)  # in place on the view

    def visit_counts(self) -> torch.Tensor:
        """``[runs * max_cells * num_actions]`` update counts in the table's dtype
        (``alpha_visits`` only; cells never visited, new ones included, have 0)."""
        table = self.q.table
        if self._visits is None:
            self._visits = torch.zeros(table.numel(), dtype=table.dtype, device=table.device)
        return self._visits

    @property
    def live_traces(self) -> int:
        """Number of live (state, action) trace entries over all robots (tables)."""
        return 0 if self._length is None else int(self._length.sum())

    # ------------------------------------------------------------------ update
    def update(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Applies one Figure-2 step per robot; returns the TD errors ``delta`` (flat, one per robot).

        ``tensordict``: ``[B]`` or ``[]`` (``[R, B]`` for a table of R runs) transitions.
        Rows whose ``"_step"`` entry is False are left out (their delta is 0).
        """
        runs = getattr(self.q, "runs", None)
        if runs is not None and (tensordict.batch_dims != 2 or tensordict.batch_size[0] != runs):
            raise ValueError(
                f"a learner of {runs} runs takes [R={runs}, B] transitions, got {tuple(tensordict.batch_size)}"
            )
        if runs is None and tensordict.batch_dims > 1:
            raise ValueError(
                f"update takes one step of B robots (batch_size [B]), got {tuple(tensordict.batch_size)}"
            )
        if tensordict.batch_dims == 0 and not self.tabular:  # one robot without a batch dimension
            tensordict = tensordict.unsqueeze(0)  # (the table path reads flat tensors: no copy needed)
        robots = tensordict.batch_size.numel()
        device = self.q.table.device if self.tabular else next(self.q.parameters()).device
        self._ensure(robots, device)
        nxt = tensordict.get("next")
        action = tensordict.get("action").reshape(-1).long()
        next_action = nxt.get("action").reshape(-1).long()
        reward = nxt.get("reward").reshape(-1)
        terminated = nxt.get("terminated").reshape(-1)
        done = nxt.get("done").reshape(-1)
        stepping = tensordict.get("_step", None)
        active = None if stepping is None else stepping.reshape(-1).to(device)
        lost = None
        if self.lost_credit == "pair":
            lost = nxt.get("lost", None)
            if lost is None:
                raise KeyError("lost_credit='pair' reads the env's ('next', 'lost') entry")
            lost = lost.reshape(-1).to(device)
            if active is not None:
                lost = lost & active
        if self.tabular:  # in place, also on a table that TorchRL losses train (requires_grad)
            with torch.no_grad():
                return self._update_table(tensordict, nxt, action, next_action, reward, terminated, done, active,
                                          lost)  # fmt: skip
        if active is not None:
            raise ValueError("partial steps ('_step') are for tables; a network learner steps every robot")
        return self._update_network(tensordict, nxt, action, next_action, reward, terminated, done)

    def _update_table(self, td, nxt, action, next_action, reward, terminated, done, active, lost):
        q = self.q
        num_actions = q.num_actions
        flat_rows = q.values.view(-1, num_actions)  # [R * max_cells, A]
        state = q.flat_index(td.get(self.state_key)).reshape(-1)
        next_state = q.flat_index(nxt.get(self.state_key)).reshape(-1)
        flat_table = flat_rows.view(-1)
        next_values = flat_rows[next_state]
        best = next_values.amax(dim=-1)
        greedy = next_values.gather(-1, next_action.unsqueeze(-1)).squeeze(-1) == best
        target = reward.to(flat_table.dtype) + self.gamma * torch.where(terminated, 0.0, best)
        visited = state * num_actions + action
        delta = target - flat_table[visited]
        if active is not None:
            delta = torch.where(active, delta, 0.0)
        counted = active  # rows whose visit counts (alpha_visits)
        if lost is not None:  # lost_credit="pair": the undone steps stay off the traces
            active = ~lost if active is None else active & ~lost
        n = self._append(visited, active)
        index, value = self._index[:, :n], self._value[:, :n]
        # Slots past a robot's trace hold 0 (a cleared trace is zeroed, not only cut short),
        # so every slot may take its step: 0 on dead slots and on robots left out, with no
        # per-slot mask. When most slots are dead (B = 4096: one robot's long trace pads
        # every row), only the live ones are gathered, in the same row-major order: the
        # table receives the same additions less the zeros (tested equal).
        traced = delta if active is None else torch.where(active, delta, 0.0)
        entries, values, per_entry = self._entries(index, value)
        if self.alpha_visits is None:
            step = values * per_entry(self.alpha * traced)
            if lost is not None:
                own = torch.where(lost, self.alpha * delta, 0.0)
        else:
            visits = self.visit_counts()
            step = values * (self._step_sizes(visits[entries]) * per_entry(traced))
            if lost is not None:
                own = torch.where(lost, self._step_sizes(visits[visited]) * delta, 0.0)
            ones = torch.ones_like(delta) if counted is None else counted.to(delta.dtype)
            visits.index_add_(0, visited, ones)
        flat_table.index_add_(0, entries.reshape(-1), step.reshape(-1))
        if lost is not None:
            flat_table.index_add_(0, visited, own)
        keep = greedy & ~done
        if lost is not None:  # a lost step that ends the episode (the step cap) still clears them
            active = active | (lost & done)
        decay = keep.to(value.dtype) * (self.gamma * self.lam)  # a cut trace is zeroed
        if active is None:
            value.mul_(decay.unsqueeze(-1))  # in place: ``value`` is a view of the traces
            self._length = self._length * keep
        else:
            value.mul_(torch.where(active, decay, 1.0).unsqueeze(-1))
            self._length = torch.where(active & ~keep, 0, self._length)
        return delta

    def _entries(self, index: torch.Tensor, value: torch.Tensor):
        """The trace entries an update adds to: ``(entries, values, per_entry)``, where
        ``per_entry`` spreads a per-robot ``[B]`` tensor over them.

        All ``[B, n]`` slots (dead ones hold 0), or, when the slots outnumber four times
        the live entries by more than 8192 (measured break-even of the gather against
        adding the zeros), the live entries alone, flat and row-major.
        """
        robots, n = index.shape
        total = int(self._length.sum())
        if robots * n <= 4 * total + 8192:
            return index, value, lambda per_robot: per_robot.unsqueeze(-1)
        length, capacity = self._length, self._index.shape[1]
        first = torch.cumsum(length, 0) - length
        offsets = (self._rows * capacity - first).repeat_interleave(length, output_size=total)
        slots = torch.arange(total, device=index.device) + offsets  # into the [B, capacity] traces
        return (self._index.view(-1).index_select(0, slots), self._value.view(-1).index_select(0, slots),
                lambda per_robot: per_robot.repeat_interleave(length, output_size=total))  # fmt: skip

    def _step_sizes(self, counts: torch.Tensor) -> torch.Tensor:
        """``alpha * k / (k + n)`` for the visit counts ``n`` (``alpha_visits = k``)."""
        denominator = self.alpha_visits + counts
        # A tensor-by-tensor division (scalar / tensor is computed as a reciprocal times
        # the scalar, which rounds differently from the division the docstring states).
        return torch.div(torch.full_like(denominator, self.alpha * self.alpha_visits), denominator)

    def _append(self, visited: torch.Tensor, active: torch.Tensor | None) -> int:
        """Adds the visited pairs' traces; returns the width that holds every live trace."""
        robots, capacity = self._index.shape
        longest = int(self._length.max())
        if longest >= capacity:  # traces live within an episode: grow
            self._index = torch.cat((self._index, torch.zeros_like(self._index)), dim=1)
            self._value = torch.cat((self._value, torch.zeros_like(self._value)), dim=1)
            capacity = self._index.shape[1]
        if self._slots.numel() != capacity or self._rows.numel() != robots:
            self._slots = torch.arange(capacity, device=visited.device)
            self._rows = torch.arange(robots, device=visited.device)
        rows = self._rows
        if self.trace != "accumulating":
            live = self._slots[:longest] < self._length.unsqueeze(-1)
            if self.trace == "replacing":
                same = live & (self._index[:, :longest] == visited.unsqueeze(-1))
            else:  # replacing_clear: every action of the visited cell (and run)
                cells = self._index[:, :longest].div(self.q.num_actions, rounding_mode="floor")
                same = live & (cells == visited.div(self.q.num_actions, rounding_mode="floor").unsqueeze(-1))
            if active is not None:
                same = same & active.unsqueeze(-1)
            self._value[:, :longest] = torch.where(same, 0.0, self._value[:, :longest])
        if active is None:
            self._index[rows, self._length] = visited
            self._value[rows, self._length] = 1.0
            self._length = self._length + 1
        else:  # rows left out keep every entry, dead slots included
            slot = (rows, self._length)
            self._index[slot] = torch.where(active, visited, self._index[slot])
            self._value[slot] = torch.where(active, 1.0, self._value[slot])
            self._length = self._length + active.long()
        return longest + 1

    def _update_network(self, td, nxt, action, next_action, reward, terminated, done):
        params = [p for p in self.q.parameters() if p.requires_grad]
        with torch.no_grad():
            next_values = self.q(nxt.clone(False)).get(self.value_key)
            next_values = next_values.reshape(-1, next_values.shape[-1])
            best = next_values.amax(dim=-1)
            greedy = next_values.gather(-1, next_action.unsqueeze(-1)).squeeze(-1) == best
            target = reward.to(best.dtype) + self.gamma * best * ~terminated
        deltas = []
        for b in range(td.batch_size.numel()):
            value = self.q(td[b : b + 1].clone(False)).get(self.value_key).reshape(-1)[action[b]]
            grads = torch.autograd.grad(value, params)
            deltas.append((target[b] - value).detach())
            for trace, grad in zip(self._param_traces[b], grads):
                trace.add_(grad)
        delta = torch.stack(deltas)
        with torch.no_grad():
            for b, traces in enumerate(self._param_traces):
                for p, trace in zip(params, traces):
                    p.add_(trace, alpha=self.alpha * float(delta[b]))
            for b, traces in enumerate(self._param_traces):
                keep = bool(greedy[b]) and not bool(done[b])
                for trace in traces:
                    trace.mul_(self.gamma * self.lam) if keep else trace.zero_()
        return delta

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Traces and settings (tensors and plain numbers only)."""
        state = {"alpha": self.alpha, "gamma": self.gamma, "lam": self.lam, "trace": self.trace,
                 "alpha_visits": self.alpha_visits, "lost_credit": self.lost_credit,
                 "robots": self._robots}  # fmt: skip
        if self._visits is not None:
            state["visits"] = self._visits.clone()
        if self.tabular and self._robots:
            # Up to the longest trace (the capacity depends on the batch's history); dead
            # slots hold value 0 already, and index 0 here (their indices are leftovers).
            n = max(int(self._length.max()), 1)
            live = torch.arange(n, device=self._index.device) < self._length.unsqueeze(-1)
            state.update(index=torch.where(live, self._index[:, :n], 0), value=self._value[:, :n].clone(),
                         length=self._length.clone())  # fmt: skip
        elif self._robots:
            state["param_traces"] = [[t.clone() for t in traces] for traces in self._param_traces]
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`; settings must match this learner's."""
        for name in ("alpha", "gamma", "lam", "trace", "alpha_visits", "lost_credit"):
            if state.get(name, PAPER.lost_credit if name == "lost_credit" else None) != getattr(self, name):
                raise ValueError(
                    f"checkpoint learner has {name}={state.get(name)!r}, this one {getattr(self, name)!r}"
                )
        self._check_state(state)  # everything, before anything is applied
        device = self.q.table.device if self.tabular else next(self.q.parameters()).device
        self._visits = state["visits"].clone().to(device) if "visits" in state else None
        self._robots = int(state["robots"])
        if self.tabular and self._robots:
            length = state["length"].clone().to(device)
            live = torch.arange(state["index"].shape[1], device=device) < length.unsqueeze(-1)
            self._index = state["index"].clone().to(device)
            self._value = torch.where(live, state["value"].to(device), 0.0)  # dead slots hold 0
            self._length = length
        elif self._robots:
            self._param_traces = [[t.clone().to(device) for t in traces] for traces in state["param_traces"]]

    def _check_state(self, state: dict) -> None:
        """Raises ``ValueError`` unless ``state`` is a consistent learner state for this table."""
        robots = state.get("robots")
        if isinstance(robots, bool) or not isinstance(robots, int) or robots < 0:
            raise ValueError(f"corrupted or mismatched checkpoint: learner 'robots' must be an int >= 0, got {robots!r}")
        if self.tabular:
            table = self.q.table
            if "visits" in state:
                check_tensor("learner", "visits", state.get("visits"), dtype=table.dtype, shape=[table.numel()],
                             low=0)  # fmt: skip
            if robots:
                index = check_tensor("learner", "index", state.get("index"), dtype=torch.int64,
                                     shape=[robots, None], low=0, high=table.numel() - 1)  # fmt: skip
                check_tensor("learner", "value", state.get("value"), dtype=table.dtype,
                             shape=list(index.shape), low=0)  # fmt: skip
                check_tensor("learner", "length", state.get("length"), dtype=torch.int64, shape=[robots],
                             low=0, high=index.shape[1])  # fmt: skip
        elif robots:
            traces = state.get("param_traces")
            shapes = [(p.dtype, p.shape) for p in self.q.parameters()]
            if not (isinstance(traces, list) and len(traces) == robots and all(
                    isinstance(t, list) and len(t) == len(shapes) for t in traces)):  # fmt: skip
                raise ValueError(f"corrupted or mismatched checkpoint: learner 'param_traces' must hold "
                                 f"{robots} lists of {len(shapes)} tensors")  # fmt: skip
            for robot in traces:
                for k, (trace, (dtype, shape)) in enumerate(zip(robot, shapes)):
                    check_tensor("learner", f"param_traces[.][{k}]", trace, dtype=dtype, shape=list(shape),
                                 finite=True)  # fmt: skip
