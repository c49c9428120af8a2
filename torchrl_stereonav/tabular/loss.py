"""Watkins' Q(lambda) as a TorchRL loss module over collector batches."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.objectives import LossModule

from torchrl_stereonav.statemap.map import HybridStateMap
from torchrl_stereonav.statemap.triggers import SplitTrigger
from torchrl_stereonav.tabular.exploration import PaperExploration
from torchrl_stereonav.tabular.q_table import TabularQ
from torchrl_stereonav.tabular.qlambda import WatkinsQLambda
from torchrl_stereonav.transforms.quantizer import CellLookup

__all__ = ["QLambdaLoss", "collector_policy", "learn_step"]


def learn_step(learner: WatkinsQLambda, trigger: SplitTrigger | None, transition: TensorDictBase,
               active: torch.Tensor | None = None) -> tuple[torch.Tensor, bool]:  # fmt: skip
    """One step of every robot: Watkins Q(lambda), then the trigger (if any) and its splits.

    Returns ``(delta, split)``: the TD errors and whether a cell was split (the cells of
    pending states are then stale). ``active`` leaves the other rows out of the trigger
    (runs that stand still; the learner reads the transition's ``"_step"``). What
    :class:`QLambdaLoss` and the step-by-step loop of
    :class:`~torchrl_stereonav.training.OnlineTrainer` both do."""
    delta = learner.update(transition)
    if trigger is None:
        return delta, False
    pairs = trigger.observe(transition, active)
    return delta, bool(pairs.numel()) and bool(trigger.split(pairs))


class QLambdaLoss(LossModule):
    """The learner (:class:`WatkinsQLambda`) and the split trigger, fed by a TorchRL
    collector's trajectory batches.

    A ``Collector`` / ``MultiSyncCollector`` (``cat_results="stack"``) batch has time
    as its last dimension: ``[T]`` for an env of batch ``()``, ``[B, T]`` for ``B``
    robots (``[R, B, T]`` for a table of R runs, an env of batch ``[R, B]``), and each
    row is one robot's consecutive steps (its ``("collector", "traj_ids")`` change
    only after a ``done``). The W workers of a ``MultiSyncCollector`` are more robots:
    ``[W, B, T]`` is read as ``[W * B, T]``, and ``[W, R, B, T]`` (workers of an env of
    batch ``[R, B]``) as run r's ``W * B`` robots, ``[R, W * B, T]``. For every step, in
    time order (all robots of a step together, as in
    :class:`~torchrl_stereonav.training.OnlineTrainer`'s step-by-step loop), :meth:`forward`:

    1. looks ``physical_state`` and ``("next", "physical_state")`` up in the map *as
       it is now* (the cells the policy saw may have been split since, by earlier
       steps of this batch or by an update the workers have not received yet);
    2. takes a' (the action Watkins' cut compares with the greedy one) from the same
       robot's next step. The last step of a batch has its a' in the next batch: it is
       held back and applied first thing in the next call, so the updates happen in
       exactly the order of the steps (a robot whose step ended its episode needs no
       a': its traces are cleared);
    3. runs one :meth:`WatkinsQLambda.update` over the robots, whose traces (one per
       robot, kept by the learner) run on across batches;
    4. feeds the ``trigger`` (fail/succeed lists, ambiguous states, action loops) and
       splits; the trigger's followers (the table and the learner) follow each split,
       and so does every ``CellLookup`` sharing the map. In one process the
       collector's policy sees each update and split at its next step; with worker
       processes call ``collector.update_policy_weights_()`` after each batch.

    Why a loss that updates in place and returns no ``"loss_*"`` entry: a Watkins
    step scales each update by per-robot traces that are state, not the gradient of
    a loss, so there is nothing to back-propagate (TorchRL's target-network updaters
    also change weights in :meth:`forward`'s stead). :meth:`forward` returns metrics
    for a logger: ``td_error`` (mean ``|delta|`` of the steps applied), ``steps``
    (transitions applied, robot-steps) and ``splits`` (splits made).

    Args:
        learner: the table's Watkins Q(lambda) learner.

    Keyword Args:
        trigger: the :class:`~torchrl_stereonav.statemap.SplitTrigger` (its followers must
            include the learner). ``None``: the map stays as it is.
        state_map: the map to look cells up in (a ``HybridStateQuantizer`` or its
            :class:`~torchrl_stereonav.statemap.HybridStateMap`); default the trigger's.

    Keys (``set_keys``): ``physical_state``, ``action``,
    ``ambiguous`` (the exploration's flag, for the trigger), ``reward``, ``done``,
    ``terminated``, ``lost`` (``lost_credit="pair"`` only) and ``traj_ids``. A batch
    without a key it needs raises a ``KeyError`` naming every missing key.

    State: :meth:`state_dict` holds the table, the map, the learner's traces, the
    trigger's windows and counters and the held-back step (tensors and plain values,
    loadable with ``weights_only=True``), so a collector run resumes exactly.
    :meth:`flush` applies the held-back step at the end of training.

    Examples:
        >>> from tensordict.nn import TensorDictSequential
        >>> from torchrl.collectors import Collector
        >>> from torchrl_stereonav.envs import StereoNavEnv
        >>> from torchrl_stereonav.statemap import SplitTrigger
        >>> from torchrl_stereonav.tabular import PaperExploration, TabularQ
        >>> from torchrl_stereonav.transforms import CellLookup, HybridStateQuantizer
        >>> quantizer, q = HybridStateQuantizer(10, 7), TabularQ(512, 5)
        >>> learner = WatkinsQLambda(q)
        >>> loss = QLambdaLoss(learner, trigger=SplitTrigger(quantizer, [q, learner]))
        >>> policy = TensorDictSequential(CellLookup(quantizer), q, PaperExploration(seed=0))
        >>> collector = Collector(StereoNavEnv(seed=0), policy, frames_per_batch=32, total_frames=96,
        ...                       auto_register_policy_transforms=False)
        >>> metrics = [loss(batch) for batch in collector]
        >>> [int(m["steps"]) for m in metrics]      # each batch's last step waits for the next batch
        [31, 32, 32]
        >>> int(loss.flush()["steps"])
        1
    """

    @dataclass
    class _AcceptedKeys:
        """The tensordict keys the loss reads."""

        physical_state: NestedKey = "physical_state"
        action: NestedKey = "action"
        ambiguous: NestedKey = "ambiguous"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        lost: NestedKey = "lost"
        traj_ids: NestedKey = ("collector", "traj_ids")

    default_keys = _AcceptedKeys
    out_keys = ["td_error", "steps", "splits"]

    def __init__(self, learner: WatkinsQLambda, *, trigger: SplitTrigger | None = None,
                 state_map: HybridStateMap | None = None) -> None:  # fmt: skip
        super().__init__()
        if not isinstance(learner, WatkinsQLambda):
            raise TypeError(f"learner must be a WatkinsQLambda, got {type(learner).__name__}")
        if trigger is not None and not isinstance(trigger, SplitTrigger):
            raise TypeError(f"trigger must be a SplitTrigger or None, got {type(trigger).__name__}")
        if state_map is not None:
            state_map = getattr(state_map, "map", state_map)
            if not isinstance(state_map, HybridStateMap):
                raise TypeError(f"state_map must be a HybridStateQuantizer or HybridStateMap, got "
                                f"{type(state_map).__name__}")  # fmt: skip
        if trigger is not None and state_map is not None and trigger.map is not state_map:
            raise ValueError("state_map must be the trigger's map (the map the splits change)")
        state_map = state_map if state_map is not None else (trigger.map if trigger is not None else None)
        if state_map is None:
            raise ValueError("a table learner looks its cells up in a map: give trigger= or state_map=")
        if trigger is not None and not any(f is learner for f in trigger.followers):
            raise ValueError("the trigger's followers must include the learner (SplitTrigger(map, [q, learner])): "
                             "its traces must follow the splits")  # fmt: skip
        if (state_map.runs or None) != (learner.q.runs or None):
            raise ValueError(f"the map has runs={state_map.runs} and the table runs={learner.q.runs}")
        self.learner, self.trigger = learner, trigger
        self.value_network = learner.q  # registered: loss.parameters() and state_dict() hold it
        self.state_map = state_map
        self._pending: TensorDictBase | None = None  # the last step of the last batch, waiting for its a'

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        needed = [keys.action, ("next", keys.reward), ("next", keys.done), ("next", keys.terminated),
                  keys.physical_state, ("next", keys.physical_state)]
        if self.trigger is not None and self.trigger.split_ambiguous:
            needed.append(keys.ambiguous)
        if self.learner.lost_credit == "pair":
            needed.append(("next", keys.lost))
        return needed

    @property
    def pending(self) -> TensorDictBase | None:
        """The held-back last step of the last batch (robot-shaped), or None."""
        return self._pending

    # ------------------------------------------------------------------ forward
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Applies every step of the batch but its last (held back for its a'), and the
        last step of the previous batch; returns ``td_error``, ``steps`` and ``splits``."""
        batch = self._checked(tensordict)
        keys = self.tensor_keys
        traj = batch.get(keys.traj_ids, None)
        done = batch.get(("next", keys.done)).reshape(*batch.batch_size)
        action = batch.get(keys.action)
        totals = [0.0, 0, self._splits()]
        if self._pending is not None:
            if self._pending.batch_size != batch.batch_size[:-1]:
                raise ValueError(f"the batch has robots {tuple(batch.batch_size[:-1])}, the previous one "
                                 f"{tuple(self._pending.batch_size)}: rows must be the same robots in every batch "
                                 "(call reset() for a new set of robots)")  # fmt: skip
            held = self._pending
            if traj is not None and held.get(keys.traj_ids, None) is not None:
                self._check_continues(held.get(keys.traj_ids), traj[..., 0],
                                      held.get(("next", keys.done)).reshape(held.batch_size), "the previous batch")  # fmt: skip
            self._apply(held, action[..., 0], totals)
        steps = batch.batch_size[-1]
        if traj is not None and steps > 1:
            self._check_continues(traj[..., :-1], traj[..., 1:], done[..., :-1], "this batch")
        # One unbind of what the updates read.
        reads = batch.select(*self.in_keys, keys.traj_ids, strict=False)
        per_step = reads.unbind(batch.batch_dims - 1)
        for t in range(steps - 1):
            self._apply(per_step[t], action[..., t + 1], totals)
        self._pending = per_step[-1].clone()
        return self._metrics(totals)

    def flush(self) -> TensorDictBase:
        """Applies the held-back step (the end of training: its a' is unknown, so every
        trace is cleared after it, as if each robot's trajectory ended there); returns
        the metrics of :meth:`forward`."""
        totals = [0.0, 0, self._splits()]
        if self._pending is not None:
            held, self._pending = self._pending, None
            self._apply(held, torch.zeros_like(held.get(self.tensor_keys.action)), totals)
            self.learner.reset_traces()
        return self._metrics(totals)

    def reset(self) -> None:
        """Drops the held-back step and clears every robot's traces (a new set of robots,
        or a collector that was reset)."""
        self._pending = None
        self.learner.reset_traces()

    def _splits(self) -> int:
        return 0 if self.trigger is None else int(self.trigger.splits.sum())

    def _metrics(self, totals: list) -> TensorDictBase:
        td_error, steps, splits_before = totals
        return TensorDict({"td_error": torch.tensor(td_error / max(steps, 1), dtype=torch.float64),
                           "steps": torch.tensor(steps), "splits": torch.tensor(self._splits() - splits_before)},
                          [])  # fmt: skip

    def _checked(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not isinstance(tensordict, TensorDictBase):
            raise TypeError(f"tensordict must be a TensorDict batch, got {type(tensordict).__name__}")
        if tensordict.batch_dims < 1 or tensordict.batch_size[-1] < 1:
            raise ValueError(f"a batch has time as its last dimension ([T], [B, T] or [R, B, T]), got batch_size "
                             f"{tuple(tensordict.batch_size)}")  # fmt: skip
        if ("collector", "mask") in tensordict.keys(True):
            raise ValueError("split_trajs=True batches are padded per trajectory: collect with split_trajs=False, "
                             "so that each row is one robot's consecutive steps")  # fmt: skip
        present = set(tensordict.keys(True))
        missing = [k for k in self.in_keys if (k if isinstance(k, str) else tuple(k)) not in present]
        if missing:
            raise KeyError(f"the batch lacks {missing}; QLambdaLoss reads {self.in_keys} (the env's entries and "
                           "the policy's 'action' and 'ambiguous')")  # fmt: skip
        runs = self.learner.q.runs
        robots, steps = tensordict.batch_size[:-1], tensordict.batch_size[-1]
        if runs is None and len(robots) > 1:  # [W, B, T] of stacked workers: W x B robots
            return tensordict.reshape(-1, steps)
        if runs is not None and len(robots) == 3 and robots[1] == runs:  # [W, R, B, T]: run r's robots
            return tensordict.transpose(0, 1).reshape(runs, -1, steps)
        if runs is not None and (len(robots) != 2 or robots[0] != runs):
            raise ValueError(f"a learner of {runs} runs takes [R={runs}, B, T] batches (or [W, R, B, T] of W stacked "
                             f"workers), got {tuple(tensordict.batch_size)}")  # fmt: skip
        return tensordict

    def _check_continues(self, traj_before, traj_after, done_before, where: str) -> None:
        broken = ((traj_after != traj_before) & ~done_before).reshape(-1)
        if bool(broken.any()):
            k = int(broken.nonzero()[0])
            before, after = traj_before.reshape(-1)[k], traj_after.reshape(-1)[k]
            raise ValueError(f"a trajectory of {where} (id {int(before)}) goes on as trajectory {int(after)} without "
                             "ending: rows must be one robot's consecutive steps (Collector, or MultiSyncCollector "
                             "with cat_results='stack'; call reset() after collector.reset())")  # fmt: skip

    def _apply(self, step: TensorDictBase, next_action: torch.Tensor, totals: list) -> None:
        """One update of every robot: fresh cells, a', the learner, the trigger and its splits."""
        keys = self.tensor_keys
        # what the learner and the trigger read, under their names
        nxt = {name: step.get(("next", getattr(keys, name))) for name in ("reward", "done", "terminated")}
        if self.learner.lost_credit == "pair":
            nxt["lost"] = step.get(("next", keys.lost))
        physical, next_physical = step.get(keys.physical_state), step.get(("next", keys.physical_state))
        nxt.update(action=next_action, physical_state=next_physical)
        nxt[self.learner.state_key] = self.state_map.lookup(next_physical).to(next_physical.device)
        entries = {"action": step.get(keys.action), "physical_state": physical, "next": nxt,
                   self.learner.state_key: self.state_map.lookup(physical).to(physical.device)}  # fmt: skip
        if self.trigger is not None and self.trigger.split_ambiguous:
            entries["ambiguous"] = step.get(keys.ambiguous)
        transition = TensorDict(entries, step.batch_size)
        delta, _ = learn_step(self.learner, self.trigger, transition)
        totals[0] += float(delta.abs().sum())
        totals[1] += delta.numel()

    # ------------------------------------------------------------------ state
    def get_extra_state(self) -> dict:
        pending = None if self._pending is None else {"batch_size": list(self._pending.batch_size),
                                                      "entries": self._pending.to_dict()}  # fmt: skip
        return {"learner": self.learner.state_dict(),
                "trigger": None if self.trigger is None else self.trigger.state_dict(), "pending": pending}

    def set_extra_state(self, state: dict) -> None:
        if not isinstance(state, dict) or not {"learner", "trigger", "pending"} <= set(state):
            raise ValueError("corrupted or mismatched QLambdaLoss state: needs 'learner', 'trigger' and 'pending'")
        if (state["trigger"] is None) != (self.trigger is None):
            raise ValueError("QLambdaLoss state: a trigger's state needs a loss with a trigger, and back")
        pending = state["pending"]
        if pending is not None and not (isinstance(pending, dict) and isinstance(pending.get("entries"), dict)
                                        and isinstance(pending.get("batch_size"), list)):  # fmt: skip
            raise ValueError("QLambdaLoss state: 'pending' must be None or {'batch_size': [...], 'entries': {...}}")
        self.learner.load_state_dict(state["learner"])
        if self.trigger is not None:
            self.trigger.load_state_dict(state["trigger"])
        self._pending = None if pending is None else TensorDict(pending["entries"], pending["batch_size"])


def collector_policy(env: EnvBase, state_map, q: TabularQ, exploration: PaperExploration) -> TensorDictSequential:
    """``TensorDictSequential(CellLookup(state_map), q, exploration)`` with its output spec,
    the policy to give a TorchRL collector of ``env`` (the bare :class:`StereoNavEnv`).

    Why the spec: a collector calls a policy without one once on a fake step to find its
    output keys, and that call would take one decision's draws from every run's
    exploration stream. With the spec it does not, so a collector with
    ``frames_per_batch`` equal to the env's batch size (one step per batch) and
    :class:`QLambdaLoss` give exactly the tables of
    :class:`~torchrl_stereonav.training.OnlineTrainer` (tested).
    """
    shape = env.batch_size
    policy = TensorDictSequential(CellLookup(state_map), q, exploration)
    policy.spec = Composite(
        state_index=Unbounded(shape, dtype=torch.int64, device=env.device),
        action_value=Unbounded((*shape, q.num_actions), dtype=q.table.dtype, device=env.device),
        action=env.full_action_spec["action"].clone(),
        ambiguous=Categorical(2, shape, dtype=torch.bool, device=env.device),
        shape=shape,
    )
    return policy
