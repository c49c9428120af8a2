"""TorchRL's DQN, as its sota-implementations run it, on a StereoNavEnv pipeline.

A ``Collector`` with an epsilon-greedy ``QValueActor``, a replay buffer,
``DQNLoss`` (unmodified) with a delayed target network, ``SoftUpdate`` and Adam.
Shared by ``recipes/dqn_features.py`` and ``recipes/dqn_pixels.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate
from tqdm import tqdm

from torchrl_stereonav.config import EvalConfig, check_device, check_int, check_real, check_seeds
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig

__all__ = ["SUMMARY_KEYS", "DQNRecipeConfig", "DQNSettings", "StateFeatures", "dqn_results", "run_seeds", "test_network",
           "train_dqn"]


@dataclass(frozen=True)
class DQNSettings:
    """TorchRL's DQN as the recipes run it.

    Attributes:
        frames: environment steps (the paper preset's Figure 6 run takes about 17,400).
        frames_per_batch: collector batch.
        updates_per_batch: gradient steps per collector batch.
        batch_size: replay sample size.
        buffer_size: replay capacity.
        lr: Adam's learning rate.
        gamma: discount (the paper's 0.9).
        target_eps: ``SoftUpdate`` decay of the target network.
        eps_init: exploration epsilon at the start, annealed linearly over half the frames.
        eps_end: exploration epsilon after half the frames.
    """

    frames: int = 17_408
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
class DQNRecipeConfig:
    """What the DQN recipes share (each field is a command-line option, the nested ones
    dotted: ``--dqn.lr``, ``--env.max_episode_steps``, ``--eval.starts``); each recipe mixes
    it with ``RunOptions`` and its own fields. Validated on construction.

    Attributes:
        seeds: the runs, trained one after another (each seeds the env, the network and
            the exploration).
        envs: robots stepped together by the collector.
        device: torch device of the env, the network and the replay buffer.
        env: the task (:class:`~torchrl_stereonav.envs.StereoNavConfig`).
        dqn: the learner (:class:`DQNSettings`).
        eval: the greedy tests (:class:`~torchrl_stereonav.config.EvalConfig`).
    """

    seeds: tuple[int, ...] = tuple(range(8))
    envs: int = 8
    device: str = "cpu"
    env: StereoNavConfig = field(default_factory=StereoNavConfig)
    dqn: DQNSettings = field(default_factory=DQNSettings)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_int("envs", self.envs, 1)
        check_device("device", self.device)
        for name, kind in (("env", StereoNavConfig), ("dqn", DQNSettings), ("eval", EvalConfig)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"{name} must be a {kind.__name__}, got {type(getattr(self, name)).__name__}")
        after = getattr(super(), "__post_init__", None)  # a mixed-in config's checks
        if after is not None:
            after()


class StateFeatures(nn.Module):
    """``(x_left, d')`` int64 -> float features for a network: x_left to [-1, 1], d' / 32
    (the recipes' MLPs on ``physical_state``).

    Examples:
        >>> StateFeatures(320)(torch.tensor([[0, 32], [319, -16]])).tolist()
        [[-1.0, 1.0], [1.0, -0.5]]
    """

    def __init__(self, image_width: int) -> None:
        super().__init__()
        self.image_width = image_width

    def forward(self, physical_state: torch.Tensor) -> torch.Tensor:
        x = physical_state[..., 0].float() / (self.image_width - 1) * 2 - 1
        return torch.stack((x, physical_state[..., 1].float() / 32), dim=-1)


SUMMARY_KEYS = ("eval_success_rate", "eval_mean_steps", "steps_ratio_to_oracle", "spl", "train_catches")
"""The per-seed figures a DQN recipe summarizes over seeds (mean, 95% interval, IQM)."""


def run_seeds(config: DQNRecipeConfig, run: Any, train_and_test: Callable[[int], tuple[dict, list, float]], *,
              method: str, title: str, logger: Any | None = None) -> dict:  # fmt: skip
    """A DQN recipe's seeds, one after another, with their summary over seeds, written to
    ``run``'s ``results.json`` (``run`` is the recipe's ``RunDirectory``, then marked complete).

    Each finished seed's results are written to ``out/seeds/seed{s}.json`` at once, and a
    seed found there already is not trained again: ``--resume`` after an interrupt trains
    only the seeds that had not finished (a collector cannot be restored mid-run, so an
    unfinished seed starts over; its partial CSV logs are removed first, so the logs of a
    resumed run equal an uninterrupted run's). Each seed's test figures are logged as
    ``seed{s}/eval/*`` at its last frame.

    Args:
        config: the recipe's config (its ``seeds``, and ``figures`` of its ``RunOptions``).
        run: the recipe's run directory (``path``, ``complete()``).
        train_and_test: ``seed -> (evaluation, curve, train_seconds)``: the greedy tests'
            figures (:func:`~torchrl_stereonav.training.evaluate`), :func:`train_dqn`'s curve
            and the training time; each seed's entry is their :func:`dqn_results`.
        method: a description of the learner.
        title: the learning-curve figure's title (``out/learning_curve.png``).
        logger: the recipe's TorchRL logger.

    Returns:
        ``{"method", "seeds", "summary": {key: mean, 95% interval, IQM}, "runs": [per seed],
        "wall_seconds"}``.
    """
    import json
    import shutil
    import time

    import matplotlib.pyplot as plt
    from torchrl.record.loggers import CSVLogger

    from torchrl_stereonav._io import write_json
    from torchrl_stereonav.plotting import save_figure
    from torchrl_stereonav.stats import summarize

    started = time.perf_counter()
    out, seeds = Path(run.path), config.seeds
    runs, curves = [], {}
    for seed in seeds:
        path = out / "seeds" / f"seed{seed}.json"
        if path.exists():
            saved = json.loads(path.read_text())
            curves[seed] = saved.pop("curve")
            runs.append(saved)
            continue
        if isinstance(logger, CSVLogger):  # an unfinished seed's rows go before it runs again
            shutil.rmtree(Path(logger.experiment.log_dir) / "scalars" / f"seed{seed}", ignore_errors=True)
        begun = time.perf_counter()
        evaluation, curve, train_seconds = train_and_test(seed)
        result = dqn_results(method, curve, evaluation, train_seconds=train_seconds,
                             wall_seconds=time.perf_counter() - begun, seed=seed, device=config.device)  # fmt: skip
        if logger is not None:
            for key in ("eval_mean_steps", "eval_success_rate", "steps_ratio_to_oracle", "spl"):
                logger.log_scalar(f"seed{seed}/eval/{key.removeprefix('eval_')}", result[key], step=result["train_frames"])
        write_json(path, {**result, "curve": [list(c) for c in curve]})
        runs.append(result)
        curves[seed] = curve
    if config.figures:
        fig, ax = plt.subplots(figsize=(7, 4))
        for seed, curve in curves.items():
            ax.plot([f for f, _ in curve], torch.tensor([c for _, c in curve]).cumsum(0).tolist(), lw=1, label=f"seed {seed}")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("catches so far (training)")
        ax.set_title(title)
        if len(curves) <= 10:
            ax.legend(fontsize="small")
        save_figure(fig, out / "learning_curve.png")
    results = {"method": method, "seeds": list(seeds), "summary": summarize(runs, SUMMARY_KEYS), "runs": runs,
               "wall_seconds": time.perf_counter() - started}  # fmt: skip
    write_json(out / "results.json", results)
    run.complete()
    return results


def train_dqn(
    env: EnvBase,
    value_net: nn.Module,
    in_keys: Sequence[str],
    settings: DQNSettings,
    *,
    logger: Any | None = None,
    progress: bool = False,
    prefix: str = "",
) -> tuple[TensorDictModule, list[tuple[int, float]]]:
    """Trains ``value_net`` (observation -> action values) with TorchRL's DQN on ``env``.

    ``env`` should carry TorchRL's ``InitTracker`` transform, which its collectors
    expect beside a module policy (the recipes add it; without it TorchRL 0.14 warns
    and 0.15 appends it itself).

    Returns:
        ``(q_module, curve)``: a module writing ``action_value`` from ``in_keys``, and
        ``(frames, catches in that batch)`` pairs. Logs ``{prefix}train/loss`` and
        ``{prefix}train/catches_per_batch`` to ``logger``.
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
                logger.log_scalar(f"{prefix}train/loss", values["loss"].item(), step=frames)
        caught = float(data["next", "terminated"].float().sum())
        curve.append((frames, caught))
        if logger is not None:
            logger.log_scalar(f"{prefix}train/catches_per_batch", caught, step=frames)
    bar.close()
    collector.shutdown()
    return TensorDictModule(value_net, in_keys=list(in_keys), out_keys=["action_value"]), curve


def test_network(config: StereoNavConfig, q_module: nn.Module, eval_config: EvalConfig, *,
                 observation_transform: Any | None = None) -> dict:
    """A network recipe's greedy tests: :func:`~torchrl_stereonav.training.evaluate` of
    ``q_module`` (moved to the CPU) from the fixed starts of ``eval_config`` in the task
    ``config``, without gradients. ``observation_transform``: a fresh TorchRL transform
    that turns the env's outputs into the network's input (e.g. an image pipeline)."""
    from torchrl_stereonav.training import evaluate, evaluation_starts

    starts = evaluation_starts(config.replace(from_pixels=False), eval_config.starts, eval_config.seed)
    with torch.no_grad():
        return evaluate(config, None, q_module.cpu(), starts, max_steps=eval_config.max_steps, ties=eval_config.ties,
                        observation_transform=observation_transform)  # fmt: skip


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
