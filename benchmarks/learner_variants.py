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

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torchrl_stereonav.cli import config_to_dict, parse_config, write_json  # noqa: E402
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


@dataclass
class Config(ExperimentConfig):
    """The variants benchmark: every ExperimentConfig field (``--agent.x``, ``--env.x``, ``--eval.x``)
    sets the base that each variant changes."""

    seeds: tuple[int, ...] = field(default=tuple(range(32)), metadata={"help": "run seeds, e.g. 0-31"})
    out: Path = field(default=Path("results/learner_variants.json"), metadata={"help": "JSON output"})
    variants: tuple[str, ...] = field(default=tuple(VARIANTS), metadata={"help": "names of VARIANTS"})
    checkpoints: tuple[int, ...] = field(default=(10, 400), metadata={
        "help": "learning episodes after which the greedy tests run"})


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    unknown = sorted(set(args.variants) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown}; choose from {sorted(VARIANTS)}")
    seeds = args.seeds
    base = args
    starts, oracle = test_starts(base)
    rows = {}
    for name in args.variants:
        changes = VARIANTS[name]
        config = dataclasses.replace(base, agent=base.agent.replace(**changes))  # a Config: its fields too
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
    result = {"benchmark": "learner_variants", "checkpoints": list(args.checkpoints), "seeds": list(seeds),
              "base": config_to_dict(ExperimentConfig(seeds=seeds, env=base.env, agent=base.agent, eval=base.eval)),
              "oracle_mean_steps": float(oracle.double().mean()), "variants": rows}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
