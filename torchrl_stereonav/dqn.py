"""TorchRL's DQN, as its sota-implementations run it, on a StereoNavEnv pipeline.

A ``Collector`` with an epsilon-greedy ``QValueActor``, a replay buffer,
``DQNLoss`` (unmodified) with a delayed target network, ``SoftUpdate`` and Adam.
Shared by ``recipes/dqn_features.py`` and ``recipes/dqn_pixels.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate
from tqdm import tqdm

from torchrl_stereonav.cli import RunOptions
from torchrl_stereonav.config import check_device, check_int, check_real, check_seed

__all__ = ["DQNRecipeConfig", "DQNSettings", "dqn_results", "learning_curve_figure", "train_dqn"]


@dataclass(frozen=True)
class DQNSettings:
    """Attributes:
    frames: environment steps. frames_per_batch: collector batch.
    updates_per_batch: gradient steps per batch. batch_size: replay sample.
    buffer_size: replay capacity. lr: Adam. gamma: discount.
    target_eps: SoftUpdate decay. eps_init / eps_end: exploration, annealed over half the frames.
    """

    frames: int = 20_000
    frames_per_batch: int = 64
    updates_per_batch: int = 4
    batch_size: int = 128
    buffer_size: int = 50_000
    lr: float = 1e-3
    gamma: float = 0.9
    target_eps: float = 0.99
    eps_init: float = 1.0
    eps_end: float = 0.05

    def __post_init__(self) -> None:
        for name in ("frames", "frames_per_batch", "updates_per_batch", "batch_size"):
            check_int(name, getattr(self, name), 1)
        check_int("buffer_size", self.buffer_size, self.batch_size)  # a sample must fit in the buffer
        check_real("lr", self.lr, 0.0, 1.0, open_low=True)
        check_real("gamma", self.gamma, 0.0, 1.0)
        check_real("target_eps", self.target_eps, 0.0, 1.0)
        check_real("eps_init", self.eps_init, 0.0, 1.0)
        check_real("eps_end", self.eps_end, 0.0, 1.0)


@dataclass
class DQNRecipeConfig(RunOptions):
    """What the DQN recipes share (each field is a command-line option); each recipe
    subclasses it with its own defaults and fields. Validated on construction."""

    out: Path = field(default=Path("runs/dqn"), metadata={"help": "output directory"})
    frames: int = field(default=17_408, metadata={"help": "environment steps (Figure 6 used 17,400)"})
    envs: int = field(default=8, metadata={"help": "robots stepped together by the collector"})
    batch_size: int = field(default=128, metadata={"help": "replay sample size"})
    buffer_size: int = field(default=DQNSettings.buffer_size, metadata={"help": "replay capacity"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    gamma: float = field(default=0.9, metadata={"help": "discount (the paper's 0.9)"})
    seed: int = field(default=0, metadata={"help": "seed of env, network and exploration"})
    max_episode_steps: int = field(default=200, metadata={"help": "episode / test step cap"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests"})
    eval_seed: int = field(default=2024, metadata={"help": "seed of the fixed test starts"})
    device: str = field(default="cpu", metadata={"help": "torch device"})

    def __post_init__(self) -> None:
        for name in ("frames", "envs", "max_episode_steps", "eval_starts"):
            check_int(name, getattr(self, name), 1)
        check_seed("seed", self.seed)
        check_seed("eval_seed", self.eval_seed)
        check_device("device", self.device)
        self.settings()  # the DQN's own checks (batch and buffer sizes, lr, gamma)

    def settings(self) -> DQNSettings:
        """The :class:`DQNSettings` of these options."""
        return DQNSettings(frames=self.frames, batch_size=self.batch_size, buffer_size=self.buffer_size,
                           lr=self.lr, gamma=self.gamma)  # fmt: skip


def train_dqn(
    env: EnvBase,
    value_net: nn.Module,
    in_keys: Sequence[str],
    settings: DQNSettings,
    *,
    logger: Any | None = None,
    progress: bool = False,
) -> tuple[TensorDictModule, list[tuple[int, float]]]:
    """Trains ``value_net`` (observation -> action values) with TorchRL's DQN on ``env``.

    ``env`` should carry TorchRL's ``InitTracker`` transform, which its collectors
    expect beside a module policy (the recipes add it; without it TorchRL 0.14 warns
    and 0.15 appends it itself).

    Returns:
        ``(q_module, curve)``: a module writing ``action_value`` from ``in_keys``, and
        ``(frames, catches in that batch)`` pairs. Logs ``train/loss`` and
        ``train/catches_per_batch`` to ``logger``.
    """
    spec = env.action_spec_unbatched  # one robot's action spec
    actor = QValueActor(value_net, in_keys=list(in_keys), spec=spec)
    greedy = EGreedyModule(spec, eps_init=settings.eps_init, eps_end=settings.eps_end,
                           annealing_num_steps=max(1, settings.frames // 2))  # fmt: skip
    collector = Collector(env, TensorDictSequential(actor, greedy), frames_per_batch=settings.frames_per_batch,
                          total_frames=settings.frames, device=env.device)  # fmt: skip
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(settings.buffer_size, device=env.device),
                                    batch_size=settings.batch_size)  # fmt: skip
    loss = DQNLoss(actor, action_space=spec, delay_value=True)
    loss.make_value_estimator(gamma=settings.gamma)
    target = SoftUpdate(loss, eps=settings.target_eps)
    optimiser = torch.optim.Adam(loss.parameters(), lr=settings.lr)
    frames, curve = 0, []
    bar = tqdm(total=settings.frames, disable=not progress, desc="frames")
    for data in collector:
        buffer.extend(data.reshape(-1))
        frames += data.numel()
        bar.update(data.numel())
        greedy.step(data.numel())
        if len(buffer) >= settings.batch_size:
            for _ in range(settings.updates_per_batch):
                values = loss(buffer.sample())
                optimiser.zero_grad()
                values["loss"].backward()
                optimiser.step()
                target.step()
            if logger is not None:
                logger.log_scalar("train/loss", values["loss"].item(), step=frames)
        caught = float(data["next", "terminated"].float().sum())
        curve.append((frames, caught))
        if logger is not None:
            logger.log_scalar("train/catches_per_batch", caught, step=frames)
    bar.close()
    collector.shutdown()
    return TensorDictModule(value_net, in_keys=list(in_keys), out_keys=["action_value"]), curve


def learning_curve_figure(curve: list[tuple[int, float]], title: str):
    """Cumulative training catches against environment steps (a matplotlib figure)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot([f for f, _ in curve], torch.tensor([c for _, c in curve]).cumsum(0).tolist())
    ax.set_xlabel("environment steps")
    ax.set_ylabel("catches so far (training)")
    ax.set_title(title)
    return fig


def dqn_results(method: str, curve: list[tuple[int, float]], evaluation: dict, **extra) -> dict:
    """The results.json of a DQN recipe, in the paper recipes' format.

    Args:
        method: a description of the learner.
        curve: from :func:`train_dqn`.
        evaluation: from :func:`~torchrl_stereonav.training.evaluate`.
        **extra: further entries (timings, seed, device).
    """
    return {
        "method": method,
        "train_frames": curve[-1][0] if curve else 0,
        "train_catches": int(sum(c for _, c in curve)),
        "eval_mean_steps": evaluation["mean_steps"],
        "eval_success_rate": evaluation["success_rate"],
        "eval_mean_steps_success": evaluation["mean_steps_success"],
        "oracle_mean_steps": evaluation["oracle_mean_steps"],
        "steps_ratio_to_oracle": evaluation["steps_ratio_to_oracle"],
        "spl": evaluation["spl"],
        **extra,
    }
