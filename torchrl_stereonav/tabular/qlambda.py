"""Watkins' Q(lambda), exactly the paper's Figure 2, on a table."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_stereonav._checks import check_tensor
from torchrl_stereonav.config import LOST_CREDITS, PAPER, TRACES
from torchrl_stereonav.core import as_array
from torchrl_stereonav.core import tabular as kernels
from torchrl_stereonav.core.arrays import LearnerArrays
from torchrl_stereonav.tabular.q_table import TabularQ

__all__ = ["NonFiniteValueError", "WatkinsQLambda"]


class NonFiniteValueError(FloatingPointError, ValueError):
    """A TD error or table value of Watkins Q(lambda) is not finite (its message names the
    run, cell, action and update); the learner never lets one propagate."""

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

    Input keys (TorchRL's, plus the next action): ``state_index``, ``action``, and under ``"next"``: ``reward``,
    ``terminated``, ``done``, the next state, and ``action`` = ``a'``.

    Why a learner and not a :class:`~torchrl.objectives.LossModule`: a tabular
    Q(lambda) step is not the gradient of a loss (the traces are per-step state
    that scale each update), and TorchRL's optimiser loop would add nothing.
    The learner still consumes plain transition tensordicts, so it learns online
    from env rollouts and replays recorded ones from a replay buffer.

    Batches: ``B`` robots share one table, each with its own traces. Within a step
    they take turns, in robot order: each robot's TD error is computed from the
    table as the robots before it left it, and an entry that several robots update
    in the step moves by each one's step divided by their number (the mean of their
    updates; with ``B = 1`` this is the paper's algorithm). Summing ``B`` full
    updates instead lets ``B`` robots at one aliased cell overshoot ``B`` times, and
    the paper preset diverged at ``B = 16`` (see
    :func:`torchrl_stereonav.core.tabular.qlambda_rows`).
    A non-finite TD error or table value raises :class:`NonFiniteValueError` (a
    ``FloatingPointError`` and a ``ValueError``) naming the run, cell, action and
    update; it never propagates. Runs: with a table of R runs (``TabularQ(runs=R)``) the
    transitions are ``[R, B]`` and run ``r``'s robots update only run ``r``'s
    table, so a run learns exactly what it learns alone. A ``"_step"`` entry
    (TorchRL's partial steps) leaves its False rows out: no update, traces kept.

    Splits: the learner follows the map (:class:`~torchrl_stereonav.statemap.SplitFollower`):
    every trace on a split cell's rows is cleared (the experience behind them is
    now spread over several cells); visit counts of new cells start at 0.

    The update is the kernel :func:`torchrl_stereonav.core.tabular.qlambda_rows`
    (the table and traces live on the CPU). Traces are kept sparse, as (cell, action)
    entries per robot, so an update costs time proportional to the live traces, not
    to ``|cells| x |actions|``. On networks (one trace per parameter and robot, many
    seeds at once) the same algorithm is :class:`torchrl_stereonav.neural.QLambdaTrainer`.

    Args:
        q_module: the :class:`TabularQ`.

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
        lost_credit: ``"traces"`` (the paper's Figure 2) or ``"pair"`` (not the paper;
            the ``best`` presets'). A step that loses the target is undone: the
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
        if not isinstance(q_module, TabularQ):
            raise TypeError(f"q_module must be a TabularQ, got {type(q_module).__name__}; Watkins Q(lambda) on "
                            "networks is torchrl_stereonav.neural.QLambdaTrainer")  # fmt: skip
        if lost_credit not in LOST_CREDITS:
            raise ValueError(f"lost_credit must be one of {LOST_CREDITS}, got {lost_credit!r}")
        self.lost_credit = lost_credit
        self.alpha_visits = alpha_visits
        self._visits: torch.Tensor | None = None  # [num_cells * A] update counts
        self.q = q_module
        self.alpha, self.gamma, self.lam, self.trace = float(alpha), float(gamma), float(lam), trace
        self.state_key, self.value_key = state_key, value_key
        self.updates = 0  # update calls so far (named in errors)
        self._robots = 0
        self._index = self._value = self._length = None  # sparse table traces (NumPy, [robots, capacity])
        self._shares: np.ndarray | None = None
        self._settings = np.empty(3, dtype=np.float64)
        self._settings[kernels.ALPHA], self._settings[kernels.GAMMA], self._settings[kernels.LAMBDA] = \
            self.alpha, self.gamma, self.lam  # fmt: skip
        self._options = np.empty(4, dtype=np.int64)
        self._options[kernels.TRACE_KIND] = {"accumulating": kernels.ACCUMULATING, "replacing": kernels.REPLACING,
                                             "replacing_clear": kernels.REPLACING_CLEAR}[trace]  # fmt: skip
        self._options[kernels.ALPHA_VISITS], self._options[kernels.PAIR_CREDIT] = alpha_visits or 0, lost_credit == "pair"
        self._options[kernels.NUM_ACTIONS] = q_module.num_actions

    # ------------------------------------------------------------------ traces
    def _ensure(self, robots: int) -> None:
        if robots == self._robots:
            return
        self._robots = robots
        self._index = np.zeros((robots, 16), dtype=np.int64)
        self._value = np.zeros((robots, 16), dtype=np.float64)
        self._length = np.zeros(robots, dtype=np.int64)

    def reserve(self, robots: int, steps: int) -> None:
        """Room for ``steps`` more trace entries per robot (of ``robots``): the traces grow
        here, never inside a kernel."""
        self._ensure(robots)
        need = int(self._length.max()) + steps if robots else 0
        capacity = self._index.shape[1]
        if need > capacity:
            capacity = max(need, 2 * capacity)
            index = np.zeros((robots, capacity), dtype=np.int64)
            value = np.zeros((robots, capacity), dtype=np.float64)
            index[:, : self._index.shape[1]], value[:, : self._value.shape[1]] = self._index, self._value
            self._index, self._value = index, value

    def arrays(self) -> LearnerArrays:
        """The kernels' :class:`~torchrl_stereonav.core.arrays.LearnerArrays` (:meth:`reserve` first)."""
        visits = self.visit_counts().numpy() if self.alpha_visits is not None else np.zeros(0)
        return LearnerArrays(visits, self._index, self._value, self._length, self._settings, self._options)

    def shares(self) -> np.ndarray:
        """:func:`~torchrl_stereonav.core.tabular.qlambda_rows`'s scratch ``shares`` of this
        table's size (kept: its marks stay unique between calls)."""
        if self._shares is None or self._shares.shape[1] != self.q.table.numel() + 1:
            self._shares = np.zeros((2, self.q.table.numel() + 1), dtype=np.int64)
        return self._shares

    def reset_traces(self, robots: torch.Tensor | None = None) -> None:
        """Clears the traces of all robots, or of the robots where ``robots`` (bool [B]) is True."""
        if self._robots == 0:
            return
        if robots is None:
            self._length[:] = 0
        else:
            self._length[robots.reshape(-1).cpu().numpy()] = 0

    def follow_arrays(self) -> LearnerArrays | None:
        """What :func:`~torchrl_stereonav.core.loop.split_and_follow` needs of the learner to
        follow a split (:class:`~torchrl_stereonav.statemap.SplitTrigger` passes it): its
        :meth:`arrays`, whose traces on the split cells are zeroed
        (:func:`torchrl_stereonav.core.tabular.clear_cells`). None where there is nothing to
        follow (no traces yet)."""
        if self._robots == 0:
            return None
        return self.arrays()

    def visit_counts(self) -> torch.Tensor:
        """``[runs * max_cells * num_actions]`` update counts in the table's dtype
        (``alpha_visits`` only; cells never visited, new ones included, have 0)."""
        table = self.q.table
        if self._visits is None:
            self._visits = torch.zeros(table.numel(), dtype=table.dtype)
        return self._visits

    @property
    def live_traces(self) -> int:
        """Number of live (state, action) trace entries over all robots."""
        return 0 if self._length is None else int(self._length.sum())

    def raise_non_finite(self, entry: int, update: int) -> None:
        """The error of a non-finite value at table ``entry`` (flat) in update ``update``."""
        num_actions, max_cells = self.q.num_actions, self.q.max_cells
        run, cell, action = entry // (num_actions * max_cells), entry // num_actions % max_cells, entry % num_actions
        raise NonFiniteValueError(
            f"Watkins Q(lambda): a non-finite TD error or value in run {run}, cell {cell}, action {action} at update "
            f"{update} (table value {float(self.q.values.view(-1)[entry])}); check the rewards, alpha and the inputs"
        )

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
        robots = tensordict.batch_size.numel()
        self._ensure(robots)
        nxt = tensordict.get("next")
        action, next_action = tensordict.get("action"), nxt.get("action")
        reward, terminated, done = nxt.get("reward"), nxt.get("terminated"), nxt.get("done")
        active = tensordict.get("_step", None)
        lost = None
        if self.lost_credit == "pair":
            lost = nxt.get("lost", None)
            if lost is None:
                raise KeyError("lost_credit='pair' reads the env's ('next', 'lost') entry")
        self.updates += 1
        return self._update_table(tensordict, nxt, action, next_action, reward, terminated, done, active, lost)

    def _update_table(self, td, nxt, action, next_action, reward, terminated, done, active, lost):
        q = self.q
        robots = action.numel()
        state = as_array(q.flat_index(td.get(self.state_key)), np.int64)
        next_state = as_array(q.flat_index(nxt.get(self.state_key)), np.int64)
        self.reserve(robots, 1)
        delta = np.zeros(robots, dtype=np.float64)
        status, _, entry = kernels.qlambda_rows(
            q.values.detach().numpy().reshape(-1), self.arrays(), self.shares(), robots > (q.runs or 1), state,
            as_array(action, np.int64), next_state, as_array(next_action, np.int64), as_array(reward, np.float64),
            as_array(terminated, np.bool_), as_array(done, np.bool_),
            np.zeros(robots, dtype=np.bool_) if lost is None else as_array(lost, np.bool_),
            np.ones(robots, dtype=np.bool_) if active is None else as_array(active, np.bool_),
            delta, np.empty((2, robots), dtype=np.int64),
        )  # fmt: skip
        if status == kernels.NON_FINITE:
            self.raise_non_finite(entry, self.updates)
        return torch.from_numpy(delta)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Traces and settings (tensors and plain numbers only)."""
        state = {"alpha": self.alpha, "gamma": self.gamma, "lam": self.lam, "trace": self.trace,
                 "alpha_visits": self.alpha_visits, "lost_credit": self.lost_credit, "robots": self._robots}
        if self._visits is not None:
            state["visits"] = self._visits.clone()
        if self._robots:
            # Up to the longest trace (the capacity depends on the batch's history); dead
            # slots hold 0 (their contents are leftovers).
            n = max(int(self._length.max()), 1)
            live = np.arange(n) < self._length[:, None]
            state.update(index=torch.from_numpy(np.where(live, self._index[:, :n], 0)),
                         value=torch.from_numpy(np.where(live, self._value[:, :n], 0.0)),
                         length=torch.from_numpy(self._length.copy()))  # fmt: skip
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`; settings must match this learner's."""
        defaults = {"lost_credit": PAPER.lost_credit}  # (checkpoints from before it)
        for name in ("alpha", "gamma", "lam", "trace", "alpha_visits", "lost_credit"):
            if state.get(name, defaults.get(name)) != getattr(self, name):
                raise ValueError(
                    f"checkpoint learner has {name}={state.get(name)!r}, this one {getattr(self, name)!r}"
                )
        self._check_state(state)  # everything, before anything is applied
        self._visits = state["visits"].clone() if "visits" in state else None
        self._robots = int(state["robots"])
        if self._robots:
            self._index = state["index"].numpy().copy()
            self._value = state["value"].numpy().copy()
            self._length = state["length"].numpy().copy()

    @staticmethod
    def select_run_state(state: dict, run: int, robots: int, table_size: int) -> dict:
        """Run ``run``'s part of a table learner's :meth:`state_dict` whose robots are runs
        of ``robots`` robots each, run ``r`` on entries ``r * table_size ..`` of the table:
        its robots' traces, shifted to its own table, and its visit counts (the state of
        that run's learner alone)."""
        state = dict(state)
        rows = slice(run * robots, (run + 1) * robots)
        if "length" in state:
            length = state["length"][rows].clone()
            n = max(int(length.max()), 1)
            live = torch.arange(n, device=length.device) < length.unsqueeze(-1)
            index = state["index"][rows, :n] - run * table_size
            state.update(index=torch.where(live, index, 0), value=state["value"][rows, :n].clone(), length=length,
                         robots=robots)  # fmt: skip
        if "visits" in state:
            state["visits"] = state["visits"][run * table_size : (run + 1) * table_size].clone()
        return state

    @staticmethod
    def concat_run_states(states: list[dict], runs: list[int], robots: int, table_size: int,
                          dtype: torch.dtype) -> dict:  # fmt: skip
        """The inverse of :meth:`select_run_state`: one learner state of the runs of
        ``states`` one after another (state ``i`` of ``runs[i]`` runs). A learner that has
        not stepped yet holds no traces and no visit counts: as many zero-length traces and
        zero counts, which is what its first step creates."""
        private = ("index", "value", "length", "visits")
        learner = {k: v for k, v in states[0].items() if k not in private}
        if any("visits" in s for s in states):
            learner["visits"] = torch.cat([s.get("visits", torch.zeros(r * table_size, dtype=dtype))
                                           for s, r in zip(states, runs)])  # fmt: skip
        traced = any("length" in s for s in states)
        learner["robots"] = sum(runs) * robots if traced else 0
        if traced:
            width = max(s["index"].shape[1] for s in states if "length" in s)
            index, value, length, offset = [], [], [], 0
            for part, r in zip(states, runs):
                if "length" not in part:
                    part = {"index": torch.zeros(r * robots, 1, dtype=torch.int64),
                            "value": torch.zeros(r * robots, 1, dtype=dtype),
                            "length": torch.zeros(r * robots, dtype=torch.int64)}  # fmt: skip
                pad = width - part["index"].shape[1]
                live = torch.arange(part["index"].shape[1]) < part["length"].unsqueeze(-1)
                # Trace entries index the table of all runs: shift them past the runs before.
                shifted = torch.where(live, part["index"] + offset * table_size, 0)
                index.append(torch.nn.functional.pad(shifted, (0, pad)))
                value.append(torch.nn.functional.pad(part["value"], (0, pad)))
                length.append(part["length"])
                offset += r
            learner.update(index=torch.cat(index), value=torch.cat(value), length=torch.cat(length))
        return learner

    def _check_state(self, state: dict) -> None:
        """Raises ``ValueError`` unless ``state`` is a consistent learner state for this table."""
        robots = state.get("robots")
        if isinstance(robots, bool) or not isinstance(robots, int) or robots < 0:
            raise ValueError(f"corrupted or mismatched checkpoint: learner 'robots' must be an int >= 0, got {robots!r}")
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
