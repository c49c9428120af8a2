"""DQN for many seeds at once: stacked Q networks, one env of ``[seeds, robots]``, one replay.

TorchRL's sota DQN (``sota-implementations/dqn``) as one program over N seeds:

- the env is one :class:`~torchrl_stereonav.envs.StereoNavEnv` of ``batch_size=[N, B]``
  with ``float_observation`` and its rewards scaled by ``1 / catch_reward`` (a catch +1);
  row ``s`` draws its starts from seed ``s``'s stream alone, and TorchRL's
  ``step_and_maybe_reset`` steps it;
- the Q networks are one :class:`~torchrl_stereonav.neural.StackedMLP` and the target
  networks a second one, updated softly (``torch._foreach_lerp_``, TorchRL's
  ``SoftUpdate`` arithmetic) or copied every ``hard_period`` updates;
- the replay is one TorchRL ``LazyTensorStorage`` of ``buffer_size * N`` transitions, seed
  ``s``'s ``t``-th at ``t * N + s``, so a write stores every seed's steps at once and one
  gather draws ``[N, batch_size]`` rows (one flat index: TensorDict's two-index gather took
  twice as long);
  n-step returns come from TorchRL's ``MultiStepTransform``;
- one Adam over the stacked parameters: Adam is elementwise, and the loss is the *sum* of the
  seeds' mean losses, so each seed's slice gets the gradient and the update it would get
  alone; gradient clipping, when asked for, is per seed.

Every random number of a seed comes from that seed's own streams (exploration:
:data:`~torchrl_stereonav.core.rng.EXPLORATION_STREAM`, replay indices:
:data:`~torchrl_stereonav.core.rng.REPLAY_STREAM`, initial weights: a
``torch.Generator`` seeded with it), so seed ``s`` in a batch takes the actions and computes
the losses it does alone, to float rounding (tested over the first 100 updates).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage
from torchrl.envs import MultiStepTransform

from torchrl_stereonav._checks import check_tensor, checked_device
from torchrl_stereonav.config import check_choice, check_int, check_real, check_seeds
from torchrl_stereonav.core.rng import EXPLORATION_STREAM, REPLAY_STREAM, stream_keys, uniforms
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig, StereoNavEnv
from torchrl_stereonav.neural.stacked import ACTIVATIONS, StackedMLP, StackedQValue

__all__ = ["DQNConfig", "StackedDQN", "DQNTrainer", "TARGET_UPDATES", "LOSSES"]

TARGET_UPDATES = ("soft", "hard")
LOSSES = ("l2", "smooth_l1")
_STORED = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated"),
           ("next", "truncated"), ("next", "done"))  # fmt: skip


@dataclass(frozen=True)
class DQNConfig:
    """The DQN learner of N stacked seeds (each field is a command-line option, ``--dqn.*``).

    The defaults are TorchRL's sota DQN's shape at the budget the tabular presets are compared
    at (22,016 steps a seed, 8 robots, 4 updates of 128 rows per 64 steps, a soft target at
    0.01), with the Huber loss, one-step targets, no double DQN and epsilon annealed over the
    first quarter: chosen over seeds 0-31 on the validation starts (seed 7), where they
    caught 97.6% (worst seed 76%) at 2.46x the oracle's steps against 91.6% (53%) at 3.95x
    for double DQN with the L2 loss over the first half; n-step returns, a dueling head,
    a hard target, gamma 0.95 or 0.99, wider or deeper MLPs, larger batches or more updates,
    and twice the frames measured no better (docs/reproduction.md).

    Attributes:
        frames: environment steps per seed (all its robots together).
        envs: robots per seed, stepped together.
        frames_per_batch: steps per seed between two rounds of updates (a multiple of ``envs``).
        updates_per_batch: gradient steps per round.
        batch_size: replay rows per seed and update.
        buffer_size: replay capacity per seed, in transitions.
        lr: Adam's step size.
        gamma: discount of the learner (the paper's 0.9 by default).
        double: double DQN (the online network picks the next action, the target values it).
        dueling: a dueling head (``V + A - mean A``).
        n_steps: n-step returns (TorchRL's ``MultiStepTransform``); 1 is one-step TD.
        target_update: ``"soft"`` (``target += tau (online - target)`` after every update)
            or ``"hard"`` (a copy every ``hard_period`` updates).
        tau: the soft update's rate.
        hard_period: updates between hard copies.
        loss: ``"l2"`` (TorchRL ``DQNLoss``'s default) or ``"smooth_l1"`` (Huber).
        max_grad_norm: per-seed gradient-norm clip; None clips nothing.
        eps_init: exploration probability at the start ...
        eps_end: ... annealed linearly to this ...
        eps_fraction: ... over this share of ``frames``.
        hidden: the MLP's hidden widths.
        activation: ``relu`` or ``tanh``.
    """

    frames: int = 22_016
    envs: int = 8
    frames_per_batch: int = 64
    updates_per_batch: int = 4
    batch_size: int = 128
    buffer_size: int = 50_000
    lr: float = 1e-3
    gamma: float = 0.9
    double: bool = False
    dueling: bool = False
    n_steps: int = 1
    target_update: str = "soft"
    tau: float = 0.01
    hard_period: int = 100
    loss: str = "smooth_l1"
    max_grad_norm: float | None = None
    eps_init: float = 1.0
    eps_end: float = 0.05
    eps_fraction: float = 0.25
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "relu"

    def __post_init__(self) -> None:
        for name in ("frames", "envs", "frames_per_batch", "updates_per_batch", "batch_size", "n_steps",
                     "hard_period"):  # fmt: skip
            check_int(name, getattr(self, name), 1)
        if self.frames_per_batch % self.envs:
            raise ValueError(f"frames_per_batch must be a multiple of envs ({self.envs}), got {self.frames_per_batch}")
        check_int("buffer_size", self.buffer_size, self.batch_size)
        check_real("lr", self.lr, 0.0, 1.0, open_low=True)
        check_real("gamma", self.gamma, 0.0, 1.0)
        check_real("tau", self.tau, 0.0, 1.0, open_low=True)
        check_real("eps_init", self.eps_init, 0.0, 1.0)
        check_real("eps_end", self.eps_end, 0.0, 1.0)
        check_real("eps_fraction", self.eps_fraction, 0.0, 1.0, open_low=True)
        if self.max_grad_norm is not None:
            check_real("max_grad_norm", self.max_grad_norm, 0.0, float("inf"), open_low=True)
        check_choice("target_update", self.target_update, TARGET_UPDATES)
        check_choice("loss", self.loss, LOSSES)
        check_choice("activation", self.activation, tuple(ACTIVATIONS))
        for name in ("double", "dueling"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if not isinstance(self.hidden, tuple) or not self.hidden:
            raise ValueError(f"hidden must be a non-empty tuple of widths, got {self.hidden!r}")
        for width in self.hidden:
            check_int("hidden", width, 1)

    def replace(self, **changes) -> DQNConfig:
        """A copy with some fields changed; unknown names raise ``TypeError``."""
        import dataclasses

        allowed = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - allowed)
        if unknown:
            raise TypeError(f"unknown DQNConfig field(s) {unknown}; allowed: {sorted(allowed)}")
        return dataclasses.replace(self, **changes)


class StackedDQN(nn.Module):
    """The DQN loss of N stacked seeds: online and target :class:`StackedMLP`.

    :meth:`forward` takes a replay sample ``[N, batch]`` (``observation``, ``action``,
    ``("next", "observation" | "reward" | "terminated")``, and ``steps_to_next_obs`` from
    ``MultiStepTransform``) and returns each seed's loss, ``[N]``: the mean over its rows of
    ``(Q(s, a) - y)^2`` (or Huber), ``y = r + gamma^k (1 - terminated) Q_target(s', a')``,
    ``a'`` the online argmax with ``double``, else the target's. Truncated steps bootstrap.
    """

    def __init__(self, config: DQNConfig, seeds: Sequence[int], *, in_features: int = 2, num_actions: int = 5,
                 device: torch.device | str | None = None) -> None:  # fmt: skip
        super().__init__()
        self.config = config
        self.q = StackedMLP(in_features, num_actions, seeds=seeds, hidden=config.hidden,
                            activation=config.activation, dueling=config.dueling, device=device)  # fmt: skip
        self.target = copy.deepcopy(self.q).requires_grad_(False)

    def forward(self, batch: TensorDict) -> torch.Tensor:
        cfg = self.config
        next_obs = batch.get(("next", "observation"))
        value = self.q(batch.get("observation")).gather(-1, batch.get("action").unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            target_values = self.target(next_obs)
            if cfg.double:
                best = self.q(next_obs).argmax(-1, keepdim=True)
                next_value = target_values.gather(-1, best).squeeze(-1)
            else:
                next_value = target_values.amax(-1)
            steps = batch.get("steps_to_next_obs", None)
            discount = cfg.gamma if steps is None else cfg.gamma ** steps.squeeze(-1).to(value.dtype)
            alive = (~batch.get(("next", "terminated")).squeeze(-1)).to(value.dtype)
            target = batch.get(("next", "reward")).squeeze(-1) + discount * alive * next_value
        error = value - target
        if cfg.loss == "l2":
            per_row = error.square()
        else:
            per_row = nn.functional.smooth_l1_loss(value, target, reduction="none")
        return per_row.mean(-1)

    @torch.no_grad()
    def update_target(self, updates: int) -> None:
        """The target networks after ``updates`` gradient steps (soft: every step; hard: every period)."""
        online, target = list(self.q.parameters()), list(self.target.parameters())
        if self.config.target_update == "soft":
            torch._foreach_lerp_(target, online, self.config.tau)
        elif updates % self.config.hard_period == 0:
            torch._foreach_copy_(target, online)


def clip_per_seed(parameters: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scales each seed's gradients (the leading dimension of every parameter) to a norm of at
    most ``max_norm``, as ``clip_grad_norm_`` would for that seed alone; returns the norms ``[N]``."""
    grads = [p.grad for p in parameters if p.grad is not None]
    norms = torch.stack([g.reshape(g.shape[0], -1).square().sum(-1) for g in grads]).sum(0).sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
    return norms


class DQNTrainer:
    """Trains N seeds' DQN as one program (module docstring) and keeps everything to resume.

    Args:
        env_config: the task.
        config: the learner.

    Keyword Args:
        seeds: the runs; seed ``s`` keys its env stream, exploration, replay and weights.
        device: where the env's outputs, the networks and the replay live.

    Examples:
        >>> trainer = DQNTrainer(StereoNavConfig(), DQNConfig(frames=256, envs=4, frames_per_batch=32,
        ...                                                   batch_size=16), seeds=[0, 1])
        >>> records = trainer.run()
        >>> int(records["frames"][-1]), records["catches"].shape, records["loss"].shape
        (256, torch.Size([8, 2]), torch.Size([8, 2]))
    """

    def __init__(self, env_config: StereoNavConfig, config: DQNConfig, *, seeds: Sequence[int],
                 device: torch.device | str = "cpu") -> None:  # fmt: skip
        if not isinstance(env_config, StereoNavConfig):
            raise TypeError(f"env_config must be a StereoNavConfig, got {type(env_config).__name__}")
        if not isinstance(config, DQNConfig):
            raise TypeError(f"config must be a DQNConfig, got {type(config).__name__}")
        self.seeds = check_seeds("seeds", tuple(seeds))
        self.device = checked_device(device)
        self.config, self.env_config = config, env_config.replace(column_features=False, from_pixels=False)
        n, robots = len(self.seeds), config.envs
        scale = 1.0 / env_config.catch_reward
        learning = self.env_config.replace(float_observation=True, catch_reward=1.0,
                                           lost_reward=env_config.lost_reward * scale)  # fmt: skip
        self.env = StereoNavEnv(learning, batch_size=[n, robots], seed=list(self.seeds), device=self.device)
        self.learner = StackedDQN(config, self.seeds, num_actions=learning.num_actions, device=self.device)
        # fused: one elementwise kernel for every parameter (0.24 ms a step for 32 stacked
        # 2-64-64-5 MLPs against 1.0 ms for the CPU default, which loops over them).
        self.optimizer = torch.optim.Adam(self.learner.q.parameters(), lr=config.lr, fused=True)
        self.storage = LazyTensorStorage(config.buffer_size * n, device=self.device)
        self.multistep = MultiStepTransform(config.n_steps, config.gamma) if config.n_steps > 1 else None
        self._keys = {"explore": stream_keys(self.seeds, EXPLORATION_STREAM), "replay": stream_keys(self.seeds, REPLAY_STREAM)}
        self._counters = {name: np.zeros(n, dtype=np.int64) for name in self._keys}
        self._seed_index = torch.arange(n).unsqueeze(-1)
        self.frames = 0  # per seed
        self.updates = 0
        self._written = 0  # transitions per seed written to the replay
        self._pending: TensorDict | None = None
        self._records: dict[str, list] = {"frames": [], "catches": [], "loss": []}

    # ------------------------------------------------------------------ acting
    @property
    def num_seeds(self) -> int:
        return len(self.seeds)

    def epsilon(self, frames: int | None = None) -> float:
        """The exploration probability after ``frames`` steps per seed (default: now)."""
        cfg = self.config
        frames = self.frames if frames is None else frames
        progress = min(1.0, frames / max(1.0, cfg.eps_fraction * cfg.frames))
        return cfg.eps_init + (cfg.eps_end - cfg.eps_init) * progress

    @torch.no_grad()
    def act(self, observation: torch.Tensor, epsilon: float) -> torch.Tensor:
        """Epsilon-greedy actions ``[N, B]`` of the online networks, from each seed's exploration stream."""
        n, robots = observation.shape[:2]
        greedy = self.learner.q(observation).argmax(-1)
        draws = torch.from_numpy(uniforms(self._keys["explore"], self._counters["explore"], 2 * robots))
        explore = (draws[:, :robots] < epsilon).to(self.device)
        random = (draws[:, robots:] * self.env_config.num_actions).long().to(self.device)
        return torch.where(explore, random, greedy)

    def policy(self) -> StackedQValue:
        """The greedy Q module (``observation`` -> ``action_value``) of every seed, for tests."""
        return StackedQValue(self.learner.q)

    # ------------------------------------------------------------------ learning
    def _write(self, chunk: TensorDict) -> None:
        """Stores ``[N, B, T]`` transitions (after the n-step transform), seed ``s``'s
        ``t``-th at ``(t mod buffer_size) * N + s``."""
        if self.multistep is not None:
            chunk = self.multistep.inv(chunk)
            if chunk is None:
                return
        n = self.num_seeds
        items = chunk.reshape(n, -1).transpose(0, 1).reshape(-1)  # [K * N], seed fastest
        count = items.shape[0] // n
        slots = torch.arange(self._written, self._written + count) % self.config.buffer_size
        self.storage.set((slots.unsqueeze(-1) * n + self._seed_index.T).reshape(-1), items)
        self._written += count

    def sample(self) -> TensorDict:
        """``[N, batch_size]`` replay rows, seed ``s``'s indices from its replay stream."""
        size = min(self._written, self.config.buffer_size)
        draws = uniforms(self._keys["replay"], self._counters["replay"], self.config.batch_size)
        slots = torch.from_numpy((draws * size).astype(np.int64))
        index = slots * self.num_seeds + self._seed_index
        return self.storage.get(index.reshape(-1).to(self.device)).reshape(*index.shape)

    def update(self) -> torch.Tensor:
        """One gradient step of every seed; returns the seeds' losses ``[N]``."""
        losses = self.learner(self.sample())
        self.optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()
        if self.config.max_grad_norm is not None:
            clip_per_seed(list(self.learner.q.parameters()), self.config.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        self.learner.update_target(self.updates)
        return losses.detach()

    def run(self, frames: int | None = None, *, progress: bool = False, logger: Any | None = None,
            stop: Any | None = None) -> dict[str, torch.Tensor]:  # fmt: skip
        """Trains until ``frames`` steps per seed (default: the config's), a batch at a time.

        ``stop`` (a callable of no argument) is asked after every batch; when it returns
        True the run stops there, resumable from :meth:`state_dict`. Logs ``train/catches``
        (mean over seeds, per batch), ``train/loss`` and ``train/epsilon`` to ``logger``
        against the frames per seed.

        Returns:
            :attr:`records`: ``frames`` ``[K]`` (per seed, after each batch), ``catches``
            and ``loss`` ``[K, N]`` (each seed's catches in the batch, its mean loss; NaN
            before the first update).
        """
        from tqdm import tqdm

        cfg = self.config
        total = cfg.frames if frames is None else frames
        check_int("frames", total, 0)
        steps = cfg.frames_per_batch // cfg.envs
        bar = tqdm(total=total, initial=min(self.frames, total), disable=not progress, desc="frames per seed")
        if self._pending is None:
            self._pending = self.env.reset()
        td = self._pending
        while self.frames < total:
            chunk = []
            for _ in range(steps):
                td.set("action", self.act(td.get("observation"), self.epsilon()))
                td, following = self.env.step_and_maybe_reset(td)
                chunk.append(td.select(*_STORED))
                td = following
                self.frames += cfg.envs
            self._pending = td
            chunk = torch.stack(chunk, dim=-1)  # [N, B, T]
            catches = chunk.get(("next", "terminated")).reshape(self.num_seeds, -1).sum(-1)
            self._write(chunk)
            loss = torch.full((self.num_seeds,), float("nan"))
            if min(self._written, cfg.buffer_size) >= cfg.batch_size:
                loss = torch.stack([self.update() for _ in range(cfg.updates_per_batch)]).mean(0).cpu()
            self._records["frames"].append(self.frames)
            self._records["catches"].append(catches.cpu())
            self._records["loss"].append(loss)
            bar.update(min(self.frames, total) - bar.n)
            if logger is not None:
                self.log_records(logger, start=len(self._records["frames"]) - 1)
            if stop is not None and stop():
                break
        bar.close()
        return self.records

    def log_records(self, logger: Any, start: int = 0) -> None:
        """Logs the batches from ``start`` on (all: a resumed run's replay) as :meth:`run` does:
        ``train/catches`` (mean over seeds), ``train/loss`` (mean over seeds, from the first
        update on) and ``train/epsilon`` (at the batch's start), against the frames per seed."""
        records, per_batch = self._records, self.config.frames_per_batch
        for frames, catches, loss in zip(records["frames"][start:], records["catches"][start:], records["loss"][start:]):
            logger.log_scalar("train/catches", float(catches.float().mean()), step=frames)
            logger.log_scalar("train/epsilon", self.epsilon(frames - per_batch), step=frames)
            if not math.isnan(float(loss.mean())):
                logger.log_scalar("train/loss", float(loss.mean()), step=frames)

    @property
    def records(self) -> dict[str, torch.Tensor]:
        """What :meth:`run` returns, for everything trained so far."""
        n = self.num_seeds
        return {
            "frames": torch.tensor(self._records["frames"], dtype=torch.int64),
            "catches": torch.stack(self._records["catches"]) if self._records["catches"] else torch.zeros(0, n, dtype=torch.int64),
            "loss": torch.stack(self._records["loss"]) if self._records["loss"] else torch.zeros(0, n),
        }  # fmt: skip

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything that decides the run's future, as tensors and plain numbers (safe for
        ``torch.load(weights_only=True)``): networks, Adam, replay, streams, env, pending step."""
        written = min(self._written, self.config.buffer_size) * self.num_seeds
        storage = self.storage.get(torch.arange(written)).cpu().to_dict() if written else {}
        return {
            "format": 1,
            "seeds": list(self.seeds),
            "config": _fields(self.config),
            "env_config": _fields(self.env_config),
            "q": {k: v.cpu() for k, v in self.learner.q.state_dict().items()},
            "target": {k: v.cpu() for k, v in self.learner.target.state_dict().items()},
            "optimizer": _to_cpu(self.optimizer.state_dict()),
            "storage": storage,
            "written": self._written,
            "frames": self.frames,
            "updates": self.updates,
            "counters": {name: torch.from_numpy(c.copy()) for name, c in self._counters.items()},
            "env": self.env.sim_state() if self._pending is not None else None,
            "pending": self._pending.cpu().to_dict() if self._pending is not None else None,
            "multistep": (self.multistep._buffer.cpu().to_dict()
                          if self.multistep is not None and self.multistep._buffer is not None else None),  # fmt: skip
            "records": {k: v for k, v in self.records.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict` of a trainer built with the same seeds and configs; every
        mismatch is refused, naming the entry, before anything changes."""
        where = "DQN trainer"
        if not isinstance(state, dict) or state.get("format") != 1:
            raise ValueError(f"corrupted or mismatched checkpoint: {where} format must be 1")
        for name, mine in (("seeds", list(self.seeds)), ("config", _fields(self.config)),
                           ("env_config", _fields(self.env_config))):  # fmt: skip
            if state.get(name) != mine:
                raise ValueError(f"corrupted or mismatched checkpoint: {where} {name!r} is {state.get(name)!r}, "
                                 f"this trainer's is {mine!r}")  # fmt: skip
        n = self.num_seeds
        for name in ("explore", "replay"):
            check_tensor(where, f"counters.{name}", state["counters"].get(name), dtype=torch.int64, shape=[n], low=0)
        records = state["records"]
        k = check_tensor(where, "records.frames", records.get("frames"), dtype=torch.int64, shape=[None], low=0).shape[0]
        check_tensor(where, "records.catches", records.get("catches"), dtype=torch.int64, shape=[k, n], low=0)
        check_tensor(where, "records.loss", records.get("loss"), dtype=torch.float32, shape=[k, n])
        self.learner.q.load_state_dict(state["q"])
        self.learner.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._written, self.frames, self.updates = int(state["written"]), int(state["frames"]), int(state["updates"])
        if state["storage"]:
            items = TensorDict.from_dict(state["storage"], batch_dims=1).to(self.device)
            self.storage.set(torch.arange(items.shape[0]), items)
        for name in ("explore", "replay"):
            self._counters[name][:] = state["counters"][name].numpy()
        if state["env"] is not None:
            self.env.load_sim_state(state["env"])
            self._pending = TensorDict.from_dict(state["pending"], batch_dims=2).to(self.device)
        if self.multistep is not None and state["multistep"] is not None:
            self.multistep._buffer = TensorDict.from_dict(state["multistep"], batch_dims=3).to(self.device)
        self._records = {"frames": records["frames"].tolist(), "catches": list(records["catches"].unbind(0)),
                         "loss": list(records["loss"].unbind(0))}  # fmt: skip


def _fields(config) -> dict:
    import dataclasses

    return {f.name: (list(v) if isinstance(v := getattr(config, f.name), tuple) else v)
            for f in dataclasses.fields(config) if f.init}  # fmt: skip


def _to_cpu(value):
    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, dict):
        return {k: _to_cpu(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_to_cpu(v) for v in value]
    return value
