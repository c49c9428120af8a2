"""Untrained baselines on StereoNavEnv: a uniform-random policy beside the oracle.

For each seed of ``--seeds``, from a seeded set of random starts, measures the
oracle's fewest steps to catch the target and what a uniform-random policy achieves
within the step cap (``runs``: one row per seed; ``summary``: mean and 95% interval
over seeds). These are the yardsticks later learning results are read against.

    python recipes/demo_rollout.py --out runs/demo
    python recipes/demo_rollout.py --seeds 0-7 --out runs/demo_8
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import torch
from torchrl.envs.utils import step_mdp
from tqdm import tqdm

from torchrl_stereonav import StereoNavConfig, StereoNavEnv
from torchrl_stereonav.cli import RunOptions, config_to_dict, run_main, start_run, write_json
from torchrl_stereonav.config import check_int, check_seeds
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.stats import summarize, summary_line


@dataclass
class Config(RunOptions):
    """Demo settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/demo"), metadata={"help": "output directory"})
    starts: int = field(default=100, metadata={"help": "number of random start poses per seed"})
    seeds: tuple[int, ...] = field(default=(0,), metadata={"help": "seeds of the starts and the random policy, e.g. 0-7"})
    env: StereoNavConfig = field(default_factory=StereoNavConfig, metadata={"help": "the task"})

    def __post_init__(self) -> None:
        check_int("starts", self.starts, 1)
        self.seeds = check_seeds("seeds", self.seeds)


FIGURES = ("oracle_mean_steps", "random_success_rate", "random_mean_lost_events")


def rollout(config: Config, seed: int, progress: bool) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """One seed: its starts, the oracle's fewest steps and the random policy's episodes.
    Returns its results row, the oracle's steps and the random policy's (-1: not caught)."""
    env = StereoNavEnv(config.env, batch_size=[config.starts], seed=seed)
    td = env.reset()
    oracle = plan(env.config, td["start_pose"], td["target_position"]).steps

    generator = torch.Generator().manual_seed(seed)
    caught_at = torch.full((config.starts,), -1)
    lost = torch.zeros(config.starts, dtype=torch.long)
    for t in tqdm(range(env.config.max_episode_steps), disable=not progress, desc=f"random policy, seed {seed}"):
        td["action"] = torch.randint(0, env.config.num_actions, env.batch_size, generator=generator)
        stepped = env.step(td)
        out = stepped["next"]
        running = caught_at < 0
        lost += (out["lost"] & running).long()
        caught_at[running & out["terminated"].squeeze(-1)] = t + 1
        if bool((caught_at >= 0).all()):
            break
        td = step_mdp(stepped)

    success = caught_at >= 0
    row = {
        "seed": seed,
        "oracle_mean_steps": round(float(oracle.double().mean()), 4),
        "oracle_min_steps": int(oracle.min()),
        "oracle_max_steps": int(oracle.max()),
        "random_success_rate": round(float(success.double().mean()), 4),
        "random_mean_steps_when_caught": (
            round(float(caught_at[success].double().mean()), 4) if bool(success.any()) else None
        ),
        "random_mean_lost_events": round(float(lost.double().mean()), 4),
    }
    return row, oracle, caught_at


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="demo",
                                        resumable=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    runs = []
    for seed in config.seeds:
        row, oracle, caught_at = rollout(config, seed, config.progress)
        runs.append(row)
        prefix = f"seed{seed}/" if len(config.seeds) > 1 else ""
        for i in range(config.starts):
            logger.log_scalar(f"{prefix}demo/oracle_steps", float(oracle[i]), step=i)
            logger.log_scalar(f"{prefix}demo/random_steps", float(caught_at[i]), step=i)
    summary = summarize(runs, FIGURES)
    results = {
        "starts": config.starts,
        "seeds": list(config.seeds),
        "runs": runs,
        "summary": summary,
        "max_episode_steps": config.env.max_episode_steps,
        "wall_seconds": time.perf_counter() - started,
    }
    write_json(config.out / "results.json", results)
    run_dir.complete()
    print(summary_line({"oracle steps": (summary["oracle_mean_steps"], ".2f"),
                        "random caught": (summary["random_success_rate"], ".1%"),
                        "random lost events": (summary["random_mean_lost_events"], ".2f")},
                       seeds=len(runs), seconds=results["wall_seconds"]))  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
