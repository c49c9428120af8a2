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
- prioritized replay (Schaul et al. 2016, proportional): each seed's priorities are a row of one
  ``[N, buffer_size]`` tensor and its rows are drawn by the inverse of their cumulative sum at
  that seed's uniforms, with importance weights ``(size P(i))^-beta`` over their largest.
  TorchRL's ``PrioritizedSampler`` is one sum tree over one storage, drawing from torch's
  global generator, so it would mix the seeds' rows and streams (and its C++ segment trees
  do not load against every torch build);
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
from dataclasses import dataclass
from typing import Annotated, Any, Sequence

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage
from torchrl.envs import MultiStepTransform

from torchrl_stereonav._checks import check_tensor
from torchrl_stereonav.config import check_choice, check_int, check_real
from torchrl_stereonav.core.rng import EXPLORATION_STREAM, REPLAY_STREAM
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig
from torchrl_stereonav.neural.stacked import StackedMLP, StackedQValue
from torchrl_stereonav.neural.trainer import BUDGET, StackedTrainer, _to_cpu, check_learner, replace_fields

__all__ = ["DQNConfig", "StackedDQN", "DQNTrainer", "TARGET_UPDATES", "LOSSES"]

TARGET_UPDATES = ("soft", "hard")
LOSSES = ("l2", "smooth_l1")


@dataclass(frozen=True)
class DQNConfig:
    """The DQN learner of N stacked seeds (each field is a command-line option, ``--dqn.*``).

    The defaults are TorchRL's sota DQN's shape (8 robots, 4 updates of 128 rows per 64 steps,
    a soft target at 0.01) with the Huber loss, one-step targets, no double DQN, epsilon
    annealed over the first quarter, and Adam's step size annealed linearly to 0 over 176,128
    steps a seed: chosen over seeds 0-31 on the validation starts (seed 7), where they caught
    100.0% (worst seed 100%) at 1.23x the oracle's steps; at a constant step size and 22,016
    steps 97.6% (76%) at 2.46x, and more steps at a constant step size did worse. n-step
    returns, a dueling head, prioritized replay, a hard target, gamma 0.95 or 0.99, wider or
    deeper MLPs, larger batches or more updates measured no better (docs/reproduction.md).

    Attributes:
        frames: environment steps per seed (all its robots together); ``--frames`` on the
            command line, the budget's name in every recipe.
        envs: robots per seed, stepped together.
        frames_per_batch: steps per seed between two rounds of updates (a multiple of ``envs``).
        updates_per_batch: gradient steps per round.
        batch_size: replay rows per seed and update.
        buffer_size: replay capacity per seed, in transitions.
        lr: Adam's step size.
        anneal: the step size falls linearly from ``lr`` to 0 over ``frames``.
        gamma: discount of the learner (the paper's 0.9 by default).
        double: double DQN (the online network picks the next action, the target values it).
        dueling: a dueling head (``V + A - mean A``).
        n_steps: n-step returns (TorchRL's ``MultiStepTransform``); 1 is one-step TD.
        target_update: ``"soft"`` (``target += tau (online - target)`` after every update)
            or ``"hard"`` (a copy every ``hard_period`` updates).
        tau: the soft update's rate.
        hard_period: updates between hard copies.
        loss: ``"l2"`` (TorchRL ``DQNLoss``'s default) or ``"smooth_l1"`` (Huber).
        prioritized: prioritized replay (module docstring); new transitions get the seed's
            largest priority so far (at least 1), sampled ones ``|delta| + 1e-6``.
        priority_alpha: how much the priorities shape the draws (0: uniform).
        priority_beta: the importance weights' exponent.
        max_grad_norm: per-seed gradient-norm clip; None clips nothing.
        eps_init: exploration probability at the start ...
        eps_end: ... annealed linearly to this ...
        eps_fraction: ... over this share of ``frames``.
        hidden: the MLP's hidden widths.
        activation: ``relu`` or ``tanh``.
        observation: ``features`` (x_left, d') or ``pixels`` (the env's ``pixel_block``
            images, read through their :class:`~torchrl_stereonav.neural.stacked.ColumnProfile`).
    """

    frames: Annotated[int, BUDGET] = 176_128
    envs: int = 8
    frames_per_batch: int = 64
    updates_per_batch: int = 4
    batch_size: int = 128
    buffer_size: int = 50_000
    lr: float = 1e-3
    anneal: bool = True
    gamma: float = 0.9
    double: bool = False
    dueling: bool = False
    n_steps: int = 1
    target_update: str = "soft"
    tau: float = 0.01
    hard_period: int = 100
    loss: str = "smooth_l1"
    prioritized: bool = False
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    max_grad_norm: float | None = None
    eps_init: float = 1.0
    eps_end: float = 0.05
    eps_fraction: float = 0.25
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "relu"
    observation: str = "features"

    def __post_init__(self) -> None:
        check_learner(self, "updates_per_batch", "batch_size", "n_steps", "hard_period")
        check_int("buffer_size", self.buffer_size, self.batch_size)
        check_real("tau", self.tau, 0.0, 1.0, open_low=True)
        check_real("eps_init", self.eps_init, 0.0, 1.0)
        check_real("eps_end", self.eps_end, 0.0, 1.0)
        check_real("eps_fraction", self.eps_fraction, 0.0, 1.0, open_low=True)
        check_choice("target_update", self.target_update, TARGET_UPDATES)
        check_choice("loss", self.loss, LOSSES)
        check_real("priority_alpha", self.priority_alpha, 0.0, float("inf"))
        check_real("priority_beta", self.priority_beta, 0.0, 1.0)
        for name in ("anneal", "double", "dueling", "prioritized"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")

    replace = replace_fields


class StackedDQN(nn.Module):
    """The DQN loss of N stacked seeds: the online networks ``q`` (a :class:`StackedMLP`, or one
    behind a :class:`~torchrl_stereonav.neural.stacked.ColumnProfile`) and a target copy.

    :meth:`forward` takes a replay sample ``[N, batch]`` (``observation_key``, ``action``,
    ``("next", observation_key | "reward" | "terminated")``, and ``steps_to_next_obs`` from
    ``MultiStepTransform``) and returns each seed's loss, ``[N]``: the mean over its rows of
    ``(Q(s, a) - y)^2`` (or Huber), ``y = r + gamma^k (1 - terminated) Q_target(s', a')``,
    ``a'`` the online argmax with ``double``, else the target's. Truncated steps bootstrap.
    A ``"priority_weight"`` entry weights the rows (prioritized replay); the TD errors
    ``y - Q(s, a)`` are written to the batch's ``"td_error"``, as TorchRL's ``DQNLoss`` does.
    """

    def __init__(self, q: nn.Module, config: DQNConfig, observation_key: str = "observation") -> None:
        super().__init__()
        self.config = config
        self.observation_key = observation_key
        self.q = q
        self.target = copy.deepcopy(self.q).requires_grad_(False)

    def forward(self, batch: TensorDict) -> torch.Tensor:
        cfg, key = self.config, self.observation_key
        next_obs = batch.get(("next", key))
        value = self.q(batch.get(key)).gather(-1, batch.get("action").unsqueeze(-1)).squeeze(-1)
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
        if cfg.loss == "l2":
            per_row = (value - target).square()
        else:
            per_row = nn.functional.smooth_l1_loss(value, target, reduction="none")
        batch.set("td_error", (target - value).detach())
        weight = batch.get("priority_weight", None)
        return (per_row if weight is None else per_row * weight).mean(-1)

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


class DQNTrainer(StackedTrainer):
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

    config_class = DQNConfig
    streams = {"explore": EXPLORATION_STREAM, "replay": REPLAY_STREAM}
    stored_keys = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated"),
                   ("next", "truncated"), ("next", "done"))  # fmt: skip

    def __init__(self, env_config: StereoNavConfig, config: DQNConfig, *, seeds: Sequence[int],
                 device: torch.device | str = "cpu") -> None:  # fmt: skip
        super().__init__(env_config, config, seeds=seeds, device=device)
        n = self.num_seeds
        self.learner = StackedDQN(self.network(self.env_config.num_actions, self.seeds, hidden=config.hidden,
                                               activation=config.activation, dueling=config.dueling), config,
                                  observation_key=self.observation_key)  # fmt: skip
        # fused: one elementwise kernel for every parameter (0.24 ms a step for 32 stacked
        # 2-64-64-5 MLPs against 1.0 ms for the CPU default, which loops over them).
        self.optimizer = torch.optim.Adam(self.learner.q.parameters(), lr=config.lr, fused=True)
        self.storage = LazyTensorStorage(config.buffer_size * n, device=self.device)
        self.multistep = MultiStepTransform(config.n_steps, config.gamma) if config.n_steps > 1 else None
        self._written = 0  # transitions per seed written to the replay
        self.priorities = torch.zeros(n, config.buffer_size, device=self.device) if config.prioritized else None

    # ------------------------------------------------------------------ acting
    def epsilon(self, frames: int | None = None) -> float:
        """The exploration probability after ``frames`` steps per seed (default: now)."""
        cfg = self.config
        frames = self.frames if frames is None else frames
        progress = min(1.0, frames / max(1.0, cfg.eps_fraction * cfg.frames))
        return cfg.eps_init + (cfg.eps_end - cfg.eps_init) * progress

    @torch.no_grad()
    def act(self, tensordict: TensorDict) -> TensorDict:
        """Epsilon-greedy actions ``[N, B]`` of the online networks, from each seed's exploration stream."""
        observation = tensordict.get(self.observation_key)
        robots = observation.shape[1]
        greedy = self.learner.q(observation).argmax(-1)
        draws = torch.from_numpy(self.draw("explore", 2 * robots))
        explore = (draws[:, :robots] < self.epsilon()).to(self.device)
        random = (draws[:, robots:] * self.env_config.num_actions).long().to(self.device)
        return tensordict.set("action", torch.where(explore, random, greedy))

    def policy(self) -> StackedQValue:
        """The greedy Q module (``observation`` -> ``action_value``) of every seed, for tests."""
        return StackedQValue(self.learner.q, in_key=self.observation_key)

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
        if self.priorities is not None:
            top = self.priorities.amax(-1, keepdim=True).clamp_min(1.0)
            self.priorities[:, slots.to(self.device)] = top
        self._written += count

    def sample(self) -> TensorDict:
        """``[N, batch_size]`` replay rows, seed ``s``'s indices from its replay stream
        (uniform, or by priority with their ``"priority_weight"`` and ``"slot"``)."""
        cfg = self.config
        size = min(self._written, cfg.buffer_size)
        draws = torch.from_numpy(self.draw("replay", cfg.batch_size))
        if self.priorities is None:
            slots = (draws * size).long()
        else:
            p = self.priorities[:, :size].double() ** cfg.priority_alpha
            cumulative = p.cumsum(-1)
            total = cumulative[:, -1:]
            slots = torch.searchsorted(cumulative, draws.to(cumulative) * total).clamp_max(size - 1).cpu()
        index = slots * self.num_seeds + self._seed_index
        batch = self.storage.get(index.reshape(-1).to(self.device)).reshape(*index.shape)
        if self.priorities is not None:
            chosen = p.gather(-1, slots.to(self.device)) / total
            weight = (size * chosen) ** -cfg.priority_beta
            largest = (size * p.amin(-1, keepdim=True) / total) ** -cfg.priority_beta
            batch.set("priority_weight", (weight / largest).float())
            batch.set("slot", slots.to(self.device))
        return batch

    def update(self) -> torch.Tensor:
        """One gradient step of every seed; returns the seeds' losses ``[N]``."""
        batch = self.sample()
        losses = self.learner(batch)
        if self.priorities is not None:
            self.priorities.scatter_(-1, batch.get("slot"), batch.get("td_error").abs() + 1e-6)
        self.optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()
        if self.config.anneal:
            self.optimizer.param_groups[0]["lr"] = self.annealed(self.config.lr)
        if self.config.max_grad_norm is not None:
            clip_per_seed(list(self.learner.q.parameters()), self.config.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        self.learner.update_target(self.updates)
        return losses.detach()

    def learn(self, chunk: TensorDict) -> torch.Tensor | None:
        """Stores the batch, then ``updates_per_batch`` updates once a sample fits."""
        self._write(chunk)
        if min(self._written, self.config.buffer_size) < self.config.batch_size:
            return None
        return torch.stack([self.update() for _ in range(self.config.updates_per_batch)]).mean(0)

    def log_records(self, logger: Any, start: int = 0) -> None:
        super().log_records(logger, start)
        per_batch = self.config.frames_per_batch
        for frames in self._records["frames"][start:]:
            logger.log_scalar("train/epsilon", self.epsilon(frames - per_batch), step=frames)

    # ------------------------------------------------------------------ checkpoints
    def _state(self) -> dict:
        written = min(self._written, self.config.buffer_size) * self.num_seeds
        return {
            "q": {k: v.cpu() for k, v in self.learner.q.state_dict().items()},
            "target": {k: v.cpu() for k, v in self.learner.target.state_dict().items()},
            "optimizer": _to_cpu(self.optimizer.state_dict()),
            "storage": self.storage.get(torch.arange(written)).cpu().to_dict() if written else {},
            "written": self._written,
            "priorities": None if self.priorities is None else self.priorities.cpu(),
            "multistep": (self.multistep._buffer.cpu().to_dict()
                          if self.multistep is not None and self.multistep._buffer is not None else None),  # fmt: skip
        }

    def _load_state(self, state: dict) -> None:
        if self.priorities is not None:  # (checked before anything changes)
            check_tensor(type(self).__name__, "priorities", state.get("priorities"), dtype=torch.float32,
                         shape=list(self.priorities.shape), low=0)  # fmt: skip
        self.learner.q.load_state_dict(state["q"])
        self.learner.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._written = int(state["written"])
        if self.priorities is not None:
            self.priorities.copy_(state["priorities"])
        if state["storage"]:
            items = TensorDict.from_dict(state["storage"], batch_dims=1).to(self.device)
            self.storage.set(torch.arange(items.shape[0]), items)
        if self.multistep is not None and state["multistep"] is not None:
            self.multistep._buffer = TensorDict.from_dict(state["multistep"], batch_dims=3).to(self.device)
