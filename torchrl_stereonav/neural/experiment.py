"""What the stacked-network recipes share: train with resume checkpoints, test every seed, report.

``recipes/dqn_features.py``, ``recipes/ppo.py`` and ``recipes/qlambda_network.py`` are a config (on
:class:`~torchrl_stereonav.cli.StackedOptions`) and a call of :func:`run_stacked`; a recipe
prints, this module only returns and writes.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import Any

import torch

from torchrl_stereonav.neural.trainer import StackedTrainer

__all__ = ["SUMMARY_KEYS", "greedy_tests", "plot_catches", "run_stacked", "seed_results", "train_resumable"]

SUMMARY_KEYS = ("eval_success_rate", "eval_mean_steps", "steps_ratio_to_oracle", "spl", "train_catches")
"""The per-seed figures a network recipe summarizes over seeds (mean, 95% interval, IQM)."""


def train_resumable(trainer: StackedTrainer, run: Any, logger: Any, *, checkpoint_seconds: float,
                    progress: bool) -> StackedTrainer:  # fmt: skip
    """Runs ``trainer`` to its budget, resumed from ``run``'s checkpoint if it has one (its
    records replayed to ``logger``, so CSV logs equal an uninterrupted run's), saving a
    checkpoint every ``checkpoint_seconds`` and on Ctrl-C (then ``KeyboardInterrupt``)."""
    from torchrl_stereonav.rundir import Interrupt

    if run.state is not None:
        trainer.load_state_dict(run.state)
        trainer.log_records(logger)
    saved = time.monotonic()
    with Interrupt() as interrupt:

        def stop() -> bool:
            nonlocal saved
            if interrupt() or time.monotonic() - saved >= checkpoint_seconds:
                run.save(trainer.state_dict())
                saved = time.monotonic()
            return interrupt()

        trainer.run(progress=progress, logger=logger, stop=stop)
    if interrupt.asked:
        run.interrupted()
        raise KeyboardInterrupt(f"interrupted at {trainer.frames} frames per seed: --resume continues from there")
    return trainer


def run_stacked(config: Any, trainer: StackedTrainer, run: Any, logger: Any, *, method: str, title: str) -> dict:
    """A stacked-network recipe after its config: train (:func:`train_resumable`), save the
    networks (``networks.pt``), test every seed greedily from the config's fixed starts, and
    write ``results.json`` (``runs``: one entry per seed; ``summary``: mean, 95% interval and
    IQM over seeds) and ``learning_curve.png``; marks the run complete.

    ``config`` has ``seeds``, ``device``, ``env``, ``eval``, ``figures``, ``progress`` and
    ``checkpoint_seconds``.
    """
    from torchrl_stereonav._io import save_atomic, write_json
    from torchrl_stereonav.stats import summarize
    started = time.perf_counter()
    train_resumable(trainer, run, logger, checkpoint_seconds=config.checkpoint_seconds, progress=config.progress)
    train_seconds = time.perf_counter() - started
    out = Path(run.path)
    policy = copy.deepcopy(trainer.policy()).cpu()  # the tests step a CPU env
    save_atomic({"seeds": list(config.seeds), "observation": trainer.observation_key,
                 "network": policy.net.state_dict()}, out / "networks.pt")  # fmt: skip
    tests = greedy_tests(policy, config.env, config.eval)
    records = trainer.records
    runs, curves = [], {}
    for index, (seed, test) in enumerate(zip(config.seeds, tests)):
        curves[seed] = list(zip(records["frames"].tolist(), records["catches"][:, index].tolist()))
        runs.append(seed_results(method, curves[seed], test, seed=seed, device=config.device))
        for key in ("mean_steps", "success_rate", "steps_ratio_to_oracle", "spl"):
            logger.log_scalar(f"seed{seed}/eval/{key}", test[key], step=trainer.frames)
    if config.figures:
        plot_catches(curves, out / "learning_curve.png", title)
    results = {"method": method, "seeds": list(config.seeds), "summary": summarize(runs, SUMMARY_KEYS), "runs": runs,
               "train_seconds": train_seconds,
               "frames_per_second": trainer.frames * len(config.seeds) / train_seconds,
               "wall_seconds": time.perf_counter() - started}  # fmt: skip
    write_json(out / "results.json", results)
    run.complete()
    return results


def greedy_tests(policy: Any, env_config: Any, eval_config: Any) -> list[dict]:
    """Every stacked seed's greedy tests: ``policy`` (a CPU copy of a trainer's ``policy()``)
    from ``eval_config``'s fixed, seeded starts in ``env_config``'s task on the float
    observation; one :func:`~torchrl_stereonav.training.evaluate` dict per seed."""
    from torchrl_stereonav.training import evaluate, evaluation_starts

    starts = evaluation_starts(env_config, eval_config.starts, eval_config.seed)
    with torch.no_grad():
        return evaluate(env_config.replace(float_observation=True), None, policy, starts,
                        max_steps=eval_config.max_steps, ties=eval_config.ties)  # fmt: skip


def seed_results(method: str, curve: list[tuple[int, float]], evaluation: dict, **extra) -> dict:
    """One seed's entry of a network recipe's ``results.json``, in the tabular recipes' format.

    Args:
        method: a description of the learner.
        curve: ``(frames, catches in that batch)`` after each batch.
        evaluation: the seed's :func:`~torchrl_stereonav.training.evaluate` figures.
        **extra: further entries (seed, device).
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
