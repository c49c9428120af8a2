"""Greedy-test quality of learner variants on the Figure 6 set-up, over seeds.

Each variant changes AgentConfig fields from the paper's settings; every run
learns 400 episodes (B=1) and is tested greedily from the same 100 fixed starts
after 10 and after 400 episodes (the issue's two checkpoints). A diagnostic for
the reproduction work, not a paper figure: the ``n_x`` variants are not the
paper's 10 x 7 map (``benchmarks/cell_policy_bound.py`` shows why they are tried).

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
    "lambda_0.3": {"lam": 0.3},
    "lambda_0": {"lam": 0.0},
    "lambda_0_no_loop_trigger": {"lam": 0.0, "loop_window": None},
    "loop_as_failure": {"loop_as_failure": True},
    "n_x_20": {"n_x": 20},
    "n_x_20_lambda_0": {"n_x": 20, "lam": 0.0},
    "n_x_20_replacing_traces": {"n_x": 20, "trace": "replacing"},
    "n_x_16_lambda_0": {"n_x": 16, "lam": 0.0},
    "alpha_visits_10": {"alpha_visits": 10},
    "lambda_0.3_alpha_visits_10": {"lam": 0.3, "alpha_visits": 10},
    "lambda_0_alpha_visits_10": {"lam": 0.0, "alpha_visits": 10},
    "lambda_0_alpha_visits_10_no_loop_trigger": {"lam": 0.0, "alpha_visits": 10, "loop_window": None},
    "n_x_20_lambda_0_alpha_visits_10": {"n_x": 20, "lam": 0.0, "alpha_visits": 10},
}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[10, 400],
                        help="learning episodes after which the greedy tests run")
    args = parser.parse_args(argv)
    config = StereoNavEnv().config
    starts = evaluation_starts(config, 100, 2024)
    oracle = plan(config, starts["pose"], starts["target_position"]).steps
    rows = {}
    for name in args.variants:
        changes = VARIANTS[name]
        runs = []
        for seed in args.seeds:
            start = time.perf_counter()
            trainer = OnlineTrainer(StereoNavEnv(seed=seed), AgentConfig(**changes))
            run = {"seed": seed}
            for episodes in args.checkpoints:
                trainer.run(episodes=episodes - trainer.episodes)
                result = evaluate(config, trainer.quantizer, trainer.q, starts, oracle_steps=oracle)
                run[f"after_{episodes}"] = {
                    "success_rate": result["success_rate"], "mean_steps": result["mean_steps"],
                    "steps_ratio_to_oracle": result["steps_ratio_to_oracle"],
                    "new_cells": trainer.quantizer.num_cells - trainer.quantizer.initial_cells,
                }  # fmt: skip
            run["ambiguous_triggers"] = trainer.trigger.ambiguous_triggers
            run["loop_triggers"] = trainer.trigger.loop_triggers
            run["seconds"] = time.perf_counter() - start
            runs.append(run)
        rows[name] = {"changes": changes, "runs": runs}
        for episodes in args.checkpoints:
            at = [r[f"after_{episodes}"] for r in runs]
            rows[name][f"after_{episodes}"] = {
                "mean_success_rate": statistics.mean(a["success_rate"] for a in at),
                "min_success_rate": min(a["success_rate"] for a in at),
                "mean_steps_ratio_to_oracle": statistics.mean(a["steps_ratio_to_oracle"] for a in at),
                "max_steps_ratio_to_oracle": max(a["steps_ratio_to_oracle"] for a in at),
                "mean_new_cells": statistics.mean(a["new_cells"] for a in at),
                "max_new_cells": max(a["new_cells"] for a in at),
            }
    result = {"benchmark": "learner_variants", "checkpoints": args.checkpoints, "seeds": args.seeds,
              "oracle_mean_steps": float(oracle.double().mean()), "variants": rows}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
