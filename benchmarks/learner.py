"""Whole learning loop throughput: env + quantizer + policy + Q(lambda) update + splits.

Measures ``OnlineTrainer.run`` in learning steps per second (robots x loop
iterations per second) at each batch size, for the 70-cell map (10 x 7) and the
1-px map (320 x 7), beside the trivial-env framework floor (``env.step`` +
``step_mdp`` of a constant ``EnvBase``) measured in the same run. One robot is
measured twice: with the env's default observation, and with
``StereoNavConfig(column_features=False)`` (only the entries the tabular learner
reads; TorchRL's step and step_mdp pay per entry). The loop and its results are
the same in both (tested); only the env's outputs differ.

    python benchmarks/learner.py --out results/learner.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.env_throughput import TrivialEnv, env_loop, timed  # noqa: E402
from torchrl_stereonav.cli import write_json  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.training import AgentConfig, OnlineTrainer  # noqa: E402


def loop_rate(batch: int, n_x: int, frames: int, repeats: int, column_features: bool = True) -> float:
    """Median learning steps per second over ``repeats`` windows of ``frames`` robot-steps."""
    env = StereoNavEnv(batch_size=(batch,) if batch > 1 else (), seed=0, column_features=column_features)
    trainer = OnlineTrainer(env, AgentConfig(n_x=n_x))
    trainer.run(frames=max(frames // 10, batch))  # warm-up: first episodes, first splits
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        trainer.run(frames=frames)
        rates.append(frames / (time.perf_counter() - start))
    rates.sort()
    return rates[len(rates) // 2]


def env_alone(env: StereoNavEnv, actions: list[torch.Tensor]):
    """One robot's ``step_and_maybe_reset`` with no learner: the env's share of a loop step."""
    state = {"td": env.reset()}

    def call(i: int) -> None:
        td = state["td"]
        td["action"] = actions[i % len(actions)]
        state["td"] = env.step_and_maybe_reset(td)[1]

    return call


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 4096])
    parser.add_argument("--frames-b1", type=int, default=4000, help="robot-steps per window at B=1")
    parser.add_argument("--calls", type=int, default=40, help="loop iterations per window at B>1")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    actions = [torch.tensor(i % 5) for i in range(64)]
    floor_s = timed(env_loop(TrivialEnv(), actions), seconds=1.0, repeats=5)
    env_s = timed(env_alone(StereoNavEnv(seed=0), actions), seconds=1.0, repeats=5)
    rows = []
    for batch in args.batch_sizes:
        frames = args.frames_b1 if batch == 1 else args.calls * batch
        for column_features in (True, False) if batch == 1 else (True,):
            rate = {n_x: loop_rate(batch, n_x, frames, args.repeats, column_features) for n_x in (10, 320)}
            rows.append({
                "batch_size": batch,
                "column_features": column_features,
                "steps_per_s_70_cells": rate[10],
                "steps_per_s_320_segments": rate[320],
                "cost_ratio_320_over_70": rate[10] / rate[320],
                "fraction_of_floor_70_cells": rate[10] / (1.0 / floor_s) if batch == 1 else None,
            })  # fmt: skip
    result = {
        "benchmark": "learner",
        "unit": "learning steps per second (robots x loop iterations)",
        "trivial_env_floor_steps_per_s": 1.0 / floor_s,
        "stereo_nav_step_and_maybe_reset_steps_per_s": 1.0 / env_s,
        "rows": rows,
        "targets": {"b1_fraction_of_floor_at_least": 1 / 3, "cost_ratio_320_over_70_at_most": 1.5},
        "torch_threads": torch.get_num_threads(),
    }
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
