"""Untrained baselines on StereoNavEnv: a uniform-random policy beside the oracle.

From a fixed, seeded set of random starts, measures the oracle's fewest steps to
catch the target and what a uniform-random policy achieves within the step cap.
These are the yardsticks later learning results are read against.

    python recipes/demo_rollout.py --out runs/demo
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
from torchrl_stereonav.config import check_int, check_seed
from torchrl_stereonav.oracle import plan


@dataclass
class Config(RunOptions):
    """Demo settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/demo"), metadata={"help": "output directory"})
    starts: int = field(default=100, metadata={"help": "number of random start poses"})
    seed: int = field(default=0, metadata={"help": "seed of the starts and the random policy"})
    env: StereoNavConfig = field(default_factory=StereoNavConfig, metadata={"help": "the task"})

    def __post_init__(self) -> None:
        check_int("starts", self.starts, 1)
        check_seed("seed", self.seed)


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="demo",
                                        resumable=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()

    env = StereoNavEnv(config.env, batch_size=[config.starts], seed=config.seed)
    td = env.reset()
    oracle = plan(env.config, td["start_pose"], td["target_position"]).steps

    generator = torch.Generator().manual_seed(config.seed)
    caught_at = torch.full((config.starts,), -1)
    lost = torch.zeros(config.starts, dtype=torch.long)
    for t in tqdm(range(env.config.max_episode_steps), disable=not config.progress, desc="random policy"):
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
    for i in range(config.starts):
        logger.log_scalar("demo/oracle_steps", float(oracle[i]), step=i)
        logger.log_scalar("demo/random_steps", float(caught_at[i]), step=i)
    results = {
        "starts": config.starts,
        "seed": config.seed,
        "oracle_mean_steps": round(float(oracle.double().mean()), 4),
        "oracle_min_steps": int(oracle.min()),
        "oracle_max_steps": int(oracle.max()),
        "random_success_rate": round(float(success.double().mean()), 4),
        "random_mean_steps_when_caught": (
            round(float(caught_at[success].double().mean()), 4) if bool(success.any()) else None
        ),
        "random_mean_lost_events": round(float(lost.double().mean()), 4),
        "max_episode_steps": env.config.max_episode_steps,
        "wall_seconds": time.perf_counter() - started,
    }
    write_json(config.out / "results.json", results)
    run_dir.complete()
    print(f"results: {results}")
    return results


if __name__ == "__main__":
    run_main(main)
