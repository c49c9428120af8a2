"""What recipes and benchmarks share: a batch of seeded runs from one config, and its figures.

:func:`build_trainer` turns an :class:`~torchrl_stereonav.config.ExperimentConfig`
into one :class:`~torchrl_stereonav.training.OnlineTrainer` whose runs are the
config's seeds (an env of batch ``[R, B]``); :func:`test_runs` gives every run's
greedy tests and :func:`run_results` one JSON-ready row per seed, which
:func:`~torchrl_stereonav.stats.summarize` turns into means with 95% intervals.
"""

from __future__ import annotations

from typing import Any

import torch

from torchrl_stereonav.config import ExperimentConfig
from torchrl_stereonav.envs.stereo_nav import StereoNavEnv
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.training import OnlineTrainer, evaluate, evaluation_starts

__all__ = ["SUMMARY_KEYS", "build_trainer", "run_results", "test_runs", "test_starts"]

SUMMARY_KEYS = (
    "eval_success_rate", "eval_mean_steps", "steps_ratio_to_oracle", "spl", "new_cells",
    "split_events", "train_frames", "train_success_rate_last_50",
)  # fmt: skip
"""The per-run figures a recipe's ``summary`` reports (mean and 95% interval over seeds)."""


def build_trainer(config: ExperimentConfig, *, robots: int = 1, device: Any = None, **kwargs) -> OnlineTrainer:
    """One trainer for all of ``config.seeds``: R runs of ``robots`` robots each.

    ``kwargs`` go to :class:`~torchrl_stereonav.training.OnlineTrainer` (logger, replay buffer, ...).
    """
    env = StereoNavEnv(config.env, batch_size=[len(config.seeds), robots], seed=list(config.seeds), device=device)
    return OnlineTrainer(env, config.agent, **kwargs)


def test_starts(config: ExperimentConfig, starts: int | None = None, seed: int | None = None):
    """``(starts, oracle_steps)``: the fixed test starts of ``config.eval`` and the oracle's steps."""
    n = starts if starts is not None else config.eval.starts
    s = seed if seed is not None else config.eval.seed
    test_config = config.env if config.eval.max_steps is None else config.env.replace(
        max_episode_steps=config.eval.max_steps)  # fmt: skip
    given = evaluation_starts(test_config, n, s)
    return given, plan(test_config, given["pose"], given["target_position"]).steps


def test_runs(trainer: OnlineTrainer, config: ExperimentConfig, starts, oracle_steps: torch.Tensor,
              **kwargs) -> list[dict]:  # fmt: skip
    """Every run's greedy tests on ``starts`` in the task ``config.env`` (a list, one dict per run)."""
    results = evaluate(config.env, trainer.quantizer, trainer.q, starts,
                       max_steps=config.eval.max_steps, oracle_steps=oracle_steps, **kwargs)  # fmt: skip
    return results if isinstance(results, list) else [results]


def run_results(trainer: OnlineTrainer, records: list[dict], tests: list[dict]) -> list[dict]:
    """One row per run: its seed, map growth, triggers, training and test figures."""
    cells = trainer.quantizer.map
    trigger = trainer.trigger
    frames = trainer.run_frames
    rows = []
    for run, seed in enumerate(trainer.seeds):
        mine = [r for r in records if r["run"] == run]
        last = mine[-50:]
        test = tests[run]
        rows.append({
            "seed": seed,
            "initial_cells": cells.initial_cells,
            "final_cells": cells.run_cells(run),
            "new_cells": cells.run_cells(run) - cells.initial_cells,
            "split_events": int(trigger.splits[run]) if trigger is not None else 0,
            "ambiguous_triggers": int(trigger.ambiguous_triggers[run]) if trigger is not None else 0,
            "loop_triggers": int(trigger.loop_triggers[run]) if trigger is not None else 0,
            "refused_splits": int(trigger.refused[run]) if trigger is not None else 0,
            "train_episodes": len(mine),
            "train_frames": frames[run],
            "train_success_rate_last_50": sum(r["caught"] for r in last) / max(1, len(last)),
            "eval_mean_steps": test["mean_steps"],
            "eval_success_rate": test["success_rate"],
            "eval_mean_steps_success": test["mean_steps_success"],
            "oracle_mean_steps": test["oracle_mean_steps"],
            "steps_ratio_to_oracle": test["steps_ratio_to_oracle"],
            "spl": test["spl"],
        })  # fmt: skip
    return rows
