"""Greedy-test quality of learner variants on the Figure 6 set-up, over seeds.

Each variant changes AgentConfig fields from the paper's settings; for each
variant all seeds learn together as one batch of runs (B = 1 each) for 400
episodes and every run is tested greedily from the same 100 fixed starts after
10 and after 400 episodes (the reproduction issue's two checkpoints). Reports
each figure as the mean with a 95% interval over seeds. A diagnostic for the
reproduction work, not a paper figure: the ``n_x`` variants are not the paper's
10 x 7 map (``benchmarks/cell_policy_bound.py`` shows why they are tried).

    python benchmarks/learner_variants.py --out results/learner_variants.json
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torchrl_stereonav.cli import parse_seeds, write_json  # noqa: E402
from torchrl_stereonav.config import ExperimentConfig  # noqa: E402
from torchrl_stereonav.experiment import build_trainer, test_runs, test_starts  # noqa: E402
from torchrl_stereonav.stats import mean_ci  # noqa: E402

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


FIGURES = ("success_rate", "mean_steps", "steps_ratio_to_oracle", "spl", "new_cells")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", nargs="+", default=["0-31"], help="run seeds, e.g. 0-31")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[10, 400],
                        help="learning episodes after which the greedy tests run")  # fmt: skip
    args = parser.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    base = ExperimentConfig(seeds=seeds)
    starts, oracle = test_starts(base)
    rows = {}
    for name in args.variants:
        changes = VARIANTS[name]
        config = dataclasses.replace(base, agent=base.agent.replace(**changes))
        started = time.perf_counter()
        trainer = build_trainer(config)
        runs = [{"seed": seed} for seed in seeds]
        done = 0
        for episodes in args.checkpoints:
            trainer.run(episodes=episodes - done)
            done = episodes
            for run, (row, test) in enumerate(zip(runs, test_runs(trainer, config, starts, oracle))):
                row[f"after_{episodes}"] = {
                    **{k: test[k] for k in FIGURES if k in test},
                    "new_cells": trainer.quantizer.map.run_cells(run) - trainer.quantizer.map.initial_cells,
                }  # fmt: skip
        for run, row in enumerate(runs):
            row["ambiguous_triggers"] = int(trainer.trigger.ambiguous_triggers[run])
            row["loop_triggers"] = int(trainer.trigger.loop_triggers[run])
        rows[name] = {"changes": changes, "seconds": time.perf_counter() - started, "runs": runs}
        for episodes in args.checkpoints:
            at = [r[f"after_{episodes}"] for r in runs]
            rows[name][f"after_{episodes}"] = {
                **{k: mean_ci(a[k] for a in at) for k in FIGURES},
                "min_success_rate": min(a["success_rate"] for a in at),
                "max_steps_ratio_to_oracle": max(a["steps_ratio_to_oracle"] for a in at),
                "max_new_cells": max(a["new_cells"] for a in at),
            }  # fmt: skip
    result = {"benchmark": "learner_variants", "checkpoints": args.checkpoints, "seeds": list(seeds),
              "oracle_mean_steps": float(oracle.double().mean()), "variants": rows}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
