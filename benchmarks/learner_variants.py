"""Greedy-test quality of learner variants on the Figure 6 set-up, over seeds.

Each variant changes one AgentConfig field from the paper's settings; every run
learns 400 episodes (B=1) and is tested greedily from the same 100 fixed starts.
A diagnostic for the reproduction work, not a paper figure.

    python benchmarks/learner_variants.py --out results/learner_variants.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torchrl_stereonav.cli import write_json  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.oracle import plan  # noqa: E402
from torchrl_stereonav.training import AgentConfig, OnlineTrainer, evaluate, evaluation_starts  # noqa: E402

VARIANTS = {
    "paper": {},
    "alpha_0.3": {"alpha": 0.3},
    "alpha_0.1": {"alpha": 0.1},
    "replacing_traces": {"trace": "replacing"},
    "no_loop_trigger": {"loop_window": None},
    "no_forgive_clean": {"forgive_clean": False},
    "lambda_0": {"lam": 0.0},
    "loop_as_failure": {"loop_as_failure": True},
}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=400)
    args = parser.parse_args(argv)
    config = StereoNavEnv().config
    starts = evaluation_starts(config, 100, 2024)
    oracle = plan(config, starts["pose"], starts["target_position"]).steps
    rows = {}
    for name, changes in VARIANTS.items():
        runs = []
        for seed in args.seeds:
            start = time.perf_counter()
            trainer = OnlineTrainer(StereoNavEnv(seed=seed), AgentConfig(**changes))
            trainer.run(episodes=args.episodes)
            result = evaluate(config, trainer.quantizer, trainer.q, starts, oracle_steps=oracle)
            runs.append({
                "seed": seed, "success_rate": result["success_rate"], "mean_steps": result["mean_steps"],
                "new_cells": trainer.quantizer.num_cells - trainer.quantizer.initial_cells,
                "seconds": time.perf_counter() - start,
            })  # fmt: skip
        rows[name] = {
            "changes": changes,
            "mean_success_rate": statistics.mean(r["success_rate"] for r in runs),
            "mean_test_steps": statistics.mean(r["mean_steps"] for r in runs),
            "runs": runs,
        }
    result = {"benchmark": "learner_variants", "episodes": args.episodes,
              "oracle_mean_steps": float(oracle.double().mean()), "variants": rows}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
