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
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate
from tqdm import tqdm

from torchrl_stereonav.config import EvalConfig, check_device, check_seeds
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig
from torchrl_stereonav.neural.dqn import DQNConfig
from torchrl_stereonav.neural.observation import scale_physical_state

__all__ = ["SUMMARY_KEYS", "DQNRecipeConfig", "StateFeatures", "dqn_results", "plot_catches", "run_seeds",
           "test_network", "train_dqn"]


@dataclass
class DQNRecipeConfig:
    """What the DQN recipes share (each field is a command-line option, the nested ones
    dotted: ``--dqn.lr``, ``--env.max_episode_steps``, ``--eval.starts``); each recipe mixes
    it with ``RunOptions`` and its own fields. Validated on construction.

    Attributes:
        seeds: the runs, trained one after another (each seeds the env, the network and
            the exploration).
        device: torch device of the env, the network and the replay buffer.
        env: the task (:class:`~torchrl_stereonav.envs.StereoNavConfig`).
        dqn: the learner (:class:`~torchrl_stereonav.neural.DQNConfig`; ``dqn.envs`` robots
            are stepped together by the collector).
        eval: the greedy tests (:class:`~torchrl_stereonav.config.EvalConfig`).
    """

    seeds: tuple[int, ...] = tuple(range(8))
    device: str = "cpu"
    env: StereoNavConfig = field(default_factory=StereoNavConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_device("device", self.device)
        for name, kind in (("env", StereoNavConfig), ("dqn", DQNConfig), ("eval", EvalConfig)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"{name} must be a {kind.__name__}, got {type(getattr(self, name)).__name__}")
        after = getattr(super(), "__post_init__", None)  # a mixed-in config's checks
        if after is not None:
            after()


class StateFeatures(nn.Module):
    """``(x_left, d')`` int64 -> float features for a network inside the module: x_left to
    [-1, 1], d' / 32 (:func:`~torchrl_stereonav.neural.scale_physical_state`, which
    :class:`~torchrl_stereonav.neural.FloatObservation` writes as the env's ``observation``).

    Examples:
        >>> StateFeatures(320)(torch.tensor([[0, 32], [319, -16]])).tolist()
        [[-1.0, 1.0], [1.0, -0.5]]
    """

    def __init__(self, image_width: int) -> None:
        super().__init__()
        self.image_width = image_width

    def forward(self, physical_state: torch.Tensor) -> torch.Tensor:
        return scale_physical_state(physical_state, self.image_width)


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

    from torchrl.record.loggers import CSVLogger

    from torchrl_stereonav._io import write_json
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
        plot_catches(curves, out / "learning_curve.png", title)
    results = {"method": method, "seeds": list(seeds), "summary": summarize(runs, SUMMARY_KEYS), "runs": runs,
               "wall_seconds": time.perf_counter() - started}  # fmt: skip
    write_json(out / "results.json", results)
    run.complete()
    return results


def plot_catches(curves: dict[int, list[tuple[int, float]]], path: Path, title: str) -> None:
    """The learning-curve figure of network recipes: each seed's catches so far against its
    environment steps (``curves``: seed -> ``(frames, catches in that batch)`` pairs)."""
    import matplotlib.pyplot as plt

    from torchrl_stereonav.plotting import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    for seed, curve in curves.items():
        ax.plot([f for f, _ in curve], torch.tensor([c for _, c in curve]).cumsum(0).tolist(), lw=1, label=f"seed {seed}")
    ax.set_xlabel("environment steps per seed")
    ax.set_ylabel("catches so far (training)")
    ax.set_title(title)
    if len(curves) <= 10:
        ax.legend(fontsize="small")
    save_figure(fig, path)


def train_dqn(
    env: EnvBase,
    value_net: nn.Module,
    in_keys: Sequence[str],
    settings: DQNConfig,
    *,
    logger: Any | None = None,
    progress: bool = False,
    prefix: str = "",
) -> tuple[TensorDictModule, list[tuple[int, float]]]:
    """Trains ``value_net`` (observation -> action values) with TorchRL's DQN on ``env``, one
    seed: a ``Collector`` with an epsilon-greedy ``QValueActor``, a ``TensorDictReplayBuffer``,
    ``DQNLoss`` (``double_dqn`` and ``loss_function`` from ``settings``) and ``SoftUpdate``
    (``eps = 1 - tau``) or ``HardUpdate``. It reads the settings' budget, replay, optimizer,
    target and exploration fields; the network is ``value_net``, so ``hidden``, ``activation``
    and ``dueling`` are the caller's, and n-step returns are the stacked
    :class:`~torchrl_stereonav.neural.DQNTrainer`'s alone (refused here).

    ``env`` should carry TorchRL's ``InitTracker`` transform, which its collectors
    expect beside a module policy (the recipes add it; without it TorchRL 0.14 warns
    and 0.15 appends it itself).

    Returns:
        ``(q_module, curve)``: a module writing ``action_value`` from ``in_keys``, and
        ``(frames, catches in that batch)`` pairs. Logs ``{prefix}train/loss`` and
        ``{prefix}train/catches_per_batch`` to ``logger``.
    """
    if settings.n_steps != 1 or settings.dueling:
        raise ValueError(f"train_dqn takes n_steps 1 and dueling False (n-step returns and the dueling head are "
                         f"DQNTrainer's), got {settings.n_steps} and {settings.dueling}")  # fmt: skip
    spec = env.action_spec_unbatched  # one robot's action spec
    actor = QValueActor(value_net, in_keys=list(in_keys), spec=spec)
    greedy = EGreedyModule(spec, eps_init=settings.eps_init, eps_end=settings.eps_end,
                           annealing_num_steps=max(1, int(settings.eps_fraction * settings.frames)))  # fmt: skip
    collector = Collector(env, TensorDictSequential(actor, greedy), frames_per_batch=settings.frames_per_batch,
                          total_frames=settings.frames, device=env.device)  # fmt: skip
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(settings.buffer_size, device=env.device),
                                    batch_size=settings.batch_size)  # fmt: skip
    loss = DQNLoss(actor, action_space=spec, delay_value=True, double_dqn=settings.double, loss_function=settings.loss)
    loss.make_value_estimator(gamma=settings.gamma)
    if settings.target_update == "soft":
        target = SoftUpdate(loss, eps=1.0 - settings.tau)
    else:
        target = HardUpdate(loss, value_network_update_interval=settings.hard_period)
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
                if settings.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(loss.parameters(), settings.max_grad_norm)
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
