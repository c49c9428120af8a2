"""What recipes and benchmarks share: a batch of seeded runs from one config, and its figures.

:func:`build_trainer` turns an :class:`~torchrl_stereonav.config.ExperimentConfig`
into one :class:`~torchrl_stereonav.training.OnlineTrainer` whose runs are the
config's seeds (an env of batch ``[R, B]``); :func:`test_runs` gives every run's
greedy tests and :func:`run_results` one JSON-ready row per seed, which
:func:`~torchrl_stereonav.stats.summarize` turns into means with 95% intervals.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tqdm import tqdm

from torchrl_stereonav.rundir import Interrupt, RunDirectory
from torchrl_stereonav.config import ExperimentConfig, check_real
from torchrl_stereonav.envs.stereo_nav import StereoNavEnv
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.training import (
    OnlineTrainer, cat_records, evaluate, evaluation_starts, log_records, records_from_tensors, records_to_tensors,
    sort_records,
)  # fmt: skip

__all__ = ["SUMMARY_KEYS", "build_trainer", "resumed_stage", "run_results", "test_runs", "test_starts", "train_episodes"]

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
    return given, plan(test_config, given["start_pose"], given["target_position"]).steps


def test_runs(trainer: OnlineTrainer, config: ExperimentConfig, starts, oracle_steps: torch.Tensor,
              **kwargs) -> list[dict]:  # fmt: skip
    """Every run's greedy tests on ``starts`` in the task ``config.env`` (a list, one dict per run)."""
    results = evaluate(config.env, trainer.quantizer, trainer.q, starts, max_steps=config.eval.max_steps,
                       oracle_steps=oracle_steps, ties=config.eval.ties, **kwargs)  # fmt: skip
    return results if isinstance(results, list) else [results]


def run_results(trainer: OnlineTrainer, records: TensorDict, tests: list[dict]) -> list[dict]:
    """One row per run: its seed, map growth, triggers, training and test figures."""
    cells = trainer.quantizer.map
    trigger = trainer.trigger
    frames = trainer.run_frames
    run_of, caught = records["run"].numpy(), records["caught"].numpy()
    rows = []
    for run, seed in enumerate(trainer.seeds):
        mine = caught[run_of == run]  # in the records' order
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
            "train_episodes": int(mine.shape[0]),
            "train_frames": frames[run],
            "train_success_rate_last_50": int(last.sum()) / max(1, last.shape[0]),
            "eval_mean_steps": test["mean_steps"],
            "eval_success_rate": test["success_rate"],
            "eval_mean_steps_success": test["mean_steps_success"],
            "oracle_mean_steps": test["oracle_mean_steps"],
            "steps_ratio_to_oracle": test["steps_ratio_to_oracle"],
            "spl": test["spl"],
            "eval_lost_loops": test["failures"]["lost_loop"],
            "eval_turn_loops": test["failures"]["turn_loop"],
        })  # fmt: skip
    return rows


def resumed_stage(run: RunDirectory, stage: str) -> dict | None:
    """The checkpoint of ``run`` if it was resumed in ``stage`` (see :func:`train_episodes`), else None."""
    state = run.state
    return state if state is not None and state.get("stage") == stage else None


def train_episodes(trainer: OnlineTrainer, episodes: int, run: RunDirectory, records: TensorDict | None = None, *,
                   stage: str = "train", every: int = 50, seconds: float = 0.0, progress: bool = False,
                   extra: Callable[[], dict] | None = None) -> TensorDict:  # fmt: skip
    """Trains every run of ``trainer`` to ``episodes`` episodes in all, checkpointed and resumable.

    Sets every run's goal to ``episodes`` at once. The runs never wait for each other: a
    checkpoint is taken at the first chunk boundary of the fused loop (the step boundary
    of the step-by-step one) after the slowest run reaches the next multiple of ``every``
    episodes, while the faster runs are wherever they are (a run's results depend only on
    its seed, so where the checkpoints fall changes nothing). After each such stop that
    comes at least ``seconds`` after the last save (or the start; 0: after every stop), at
    the end of the stage (so a later stage that fails loses no training), and when Ctrl-C
    asks to stop (:class:`~torchrl_stereonav.rundir.Interrupt`), it saves ``{"stage",
    "trainer", "records", "extra"}`` to the run directory (the records' columns,
    :func:`~torchrl_stereonav.training.records_to_tensors`; ``extra()``: the recipe's own
    data of this stage, e.g. its test points). After a Ctrl-C it marks the run interrupted
    and raises ``KeyboardInterrupt``.

    If the run directory was resumed in ``stage`` (:func:`resumed_stage`), the first
    call loads the checkpoint: the trainer's state and the records (replayed to the
    trainer's logger); the recipe restores its ``extra`` itself. Records, logs and
    the learnt state then equal an uninterrupted run's (tested).

    Returns:
        ``records`` (the earlier stages' records of a recipe that trains in steps; None:
        none) followed by this call's, by run and then episode
        (:func:`~torchrl_stereonav.training.sort_records`): a TensorDict of batch
        ``[episodes]`` with the columns of :meth:`OnlineTrainer.run`.
    """
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an int >= 1, got {every!r}")
    check_real("seconds", seconds, 0.0, math.inf)
    if records is not None and not isinstance(records, TensorDictBase):
        raise TypeError(f"records must be None or the TensorDict train_episodes returned, got {type(records).__name__}")
    saved = resumed_stage(run, stage)
    if saved is not None:
        trainer.load_state_dict(saved["trainer"])
        records = records_from_tensors(saved["records"])
        if trainer.logger is not None:
            log_records(trainer.logger, records, runs=trainer.runs is not None)
        run.state = None  # consumed: later calls and stages go on from the trainer
    parts = [records] if records is not None else []

    def slowest() -> int:
        return min(trainer.run_episodes)

    def goal() -> int:
        return min(_per_run(trainer.episode_goal))  # all runs share their episode goals

    saved_at = time.monotonic()
    with Interrupt() as interrupt:
        bar = tqdm(total=episodes, initial=min(slowest(), episodes), disable=not progress, desc=f"{stage}: episodes")
        while not slowest() >= goal() >= episodes:
            mark = min(episodes, (slowest() // every + 1) * every)
            parts.append(trainer.run(episodes=max(0, episodes - goal()), stop=lambda: interrupt() or slowest() >= mark))
            bar.update(min(slowest(), episodes) - bar.n)
            finished = slowest() >= goal() >= episodes  # saved too: a later stage's failure loses nothing
            if interrupt() or finished or time.monotonic() - saved_at >= seconds:
                merged = cat_records(parts)
                parts.clear()  # one copy of the records: the parts go before the sort
                parts.append(sort_records(merged))  # columns: nothing to convert
                run.save({"stage": stage, "trainer": trainer.state_dict(), "records": records_to_tensors(parts[0]),
                          "extra": extra() if extra is not None else {}})  # fmt: skip
                saved_at = time.monotonic()
            if interrupt():
                run.interrupted()
                bar.close()
                raise KeyboardInterrupt(f"interrupted: the run is saved in {run.path}; continue it with --resume")
        bar.close()
    return sort_records(cat_records(parts))


def _per_run(value) -> list[int]:
    return value if isinstance(value, list) else [value]
