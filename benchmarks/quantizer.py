"""HybridStateQuantizer speed: batched lookup against one env step, and split latency.

* Lookup at B=4096: ``HybridStateQuantizer.lookup`` on the env's physical
  states, beside one ``env.step`` + ``step_mdp`` of StereoNavEnv at the same B
  (target: lookup under 10% of the step), and the whole step with the
  quantizer as a transform on the env.
* Split latency: experience lists filled from random-policy rollouts (a fail
  where the action lost the target), then ``split(cell)`` timed on every
  ambiguous cell, for the 70-cell map (10 x 7) and the 320-segment map
  (320 x 7), each split from the same recorded state.

    python benchmarks/quantizer.py --out results/quantizer.json
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import torch
from torchrl.envs import TransformedEnv

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.env_throughput import env_loop, timed  # noqa: E402
from torchrl_stereonav.cli import write_json  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.transforms import HybridStateQuantizer  # noqa: E402


def lookup_cost(batch: int, seconds: float, repeats: int) -> dict:
    env = StereoNavEnv(batch_size=[batch], seed=0, max_episode_steps=10**9)
    states = env.reset()["physical_state"]
    quantizer = HybridStateQuantizer()
    lookup_s = timed(lambda i: quantizer.lookup(states), seconds=seconds, repeats=repeats)
    generator = torch.Generator().manual_seed(0)
    actions = [torch.randint(0, 5, (batch,), generator=generator) for _ in range(64)]
    step_s = timed(env_loop(env, actions), seconds=seconds, repeats=repeats)
    transformed = TransformedEnv(StereoNavEnv(batch_size=[batch], seed=0, max_episode_steps=10**9),
                                 HybridStateQuantizer())  # fmt: skip
    step_with_s = timed(env_loop(transformed, actions), seconds=seconds, repeats=repeats)
    return {
        "batch_size": batch,
        "lookup_us": lookup_s * 1e6,
        "env_step_us": step_s * 1e6,
        "lookup_fraction_of_env_step": lookup_s / step_s,
        "env_step_with_quantizer_transform_us": step_with_s * 1e6,
        "lookups_per_s": batch / lookup_s,
    }


def filled(n_x: int, episodes_batch: int = 256, steps: int = 60) -> HybridStateQuantizer:
    """A quantizer whose experience lists hold random-policy outcomes."""
    quantizer = HybridStateQuantizer(n_x, 7)
    env = StereoNavEnv(batch_size=[episodes_batch], seed=1, max_episode_steps=10**9)
    td = env.reset()
    generator = torch.Generator().manual_seed(1)
    for _ in range(steps):
        td["action"] = torch.randint(0, 5, (episodes_batch,), generator=generator)
        out = env.step(td)
        quantizer.record(td["physical_state"], td["action"], out["next", "reward"].squeeze(-1) < 0)
        td = env.reset(out["next"].set("_reset", out["next", "done"]), set_state=False)
    return quantizer


def split_latency(n_x: int) -> dict:
    quantizer = filled(n_x)
    ambiguous = [c for c in range(quantizer.num_cells) if bool(quantizer.ambiguous_actions(c).any())]
    times, created = [], []
    for cell in ambiguous:
        trial = copy.deepcopy(quantizer)
        start = time.perf_counter()
        result = trial.split(cell)
        times.append(time.perf_counter() - start)
        created.append(len(result.new_cells))
    return {
        "map": f"{n_x} x 7",
        "initial_cells": quantizer.num_cells,
        "ambiguous_cells_split": len(ambiguous),
        "median_split_ms": statistics.median(times) * 1e3 if times else None,
        "max_split_ms": max(times) * 1e3 if times else None,
        "mean_new_cells_per_split": statistics.mean(created) if created else None,
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    result = {
        "benchmark": "quantizer",
        "lookup": lookup_cost(args.batch, args.seconds, args.repeats),
        "split": [split_latency(70 // 7), split_latency(320)],
        "targets": {"lookup_fraction_of_env_step_below": 0.10},
        "torch_threads": torch.get_num_threads(),
    }
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
