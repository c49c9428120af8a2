"""What a run has seen after a few episodes: the diagnostic behind the 10-episode target.

For each preset and each lambda of ``--lams``, the seeds learn ``--episodes`` episodes as
one batch. The benchmark then reports, as the mean over seeds: the environment steps per run,
the share of the map's (cell, action) pairs and of its cells that were ever updated, and the
share of greedy tests caught. The tests use the validation start set (seed 7), like the preset's
choice. It also reports the share of pairs with a positive value and of cells with one
(where a greedy test commits to the best action instead of drawing among untried ties),
and how many failed tests end in lost loops and turn loops (per run, of its tests). Writes
JSON to ``--out``.

    python benchmarks/early_coverage.py --out results/early_coverage.json
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.cli import parse_config, parse_seeds, write_json  # noqa: E402
from torchrl_stereonav.config import EvalConfig, ExperimentConfig  # noqa: E402
from torchrl_stereonav.experiment import build_trainer, test_runs, test_starts  # noqa: E402
from torchrl_stereonav.stats import figure_ci  # noqa: E402


@dataclass
class Config:
    """The coverage diagnostic (each field is a command-line option)."""

    out: Path = field(default=Path("results/early_coverage.json"), metadata={"help": "JSON output"})
    seeds: str = field(default="0-31", metadata={"help": "run seeds, e.g. 0-31"})
    episodes: int = field(default=10, metadata={"help": "learning episodes"})
    preset: str = field(default="best_static", metadata={"help": "agent preset (needs alpha_visits: visits are counted)"})
    lams: tuple[float, ...] = field(default=(0.8, 0.0), metadata={"help": "trace decays to compare"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests"})
    eval_seed: int = field(default=7, metadata={"help": "seed of the start set (7: validation)"})
    initial_value: float = field(default=0.0, metadata={"help": "the table's start value (agent.initial_value; "
                                                                 "> 0: optimistic, positive_pairs then counts untried ones)"})


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    seeds = parse_seeds(args.seeds)
    rows = []
    for lam in args.lams:
        base = ExperimentConfig(seeds=seeds, preset=args.preset)
        if base.agent.alpha_visits is None:
            raise SystemExit(f"early_coverage.py: error: preset {args.preset!r} has no alpha_visits: no visit counts")
        config = ExperimentConfig(seeds=seeds, preset=args.preset, env=StereoNavConfig(column_features=False),
                                  agent=base.agent.replace(lam=lam, initial_value=args.initial_value),
                                  eval=EvalConfig(starts=args.eval_starts, seed=args.eval_seed))  # fmt: skip
        trainer = build_trainer(config)
        trainer.run(episodes=args.episodes)
        cells = trainer.quantizer.map
        visits = trainer.learner.visit_counts().reshape(len(seeds), cells.max_cells, -1)
        values_of = trainer.q.values.detach().reshape(len(seeds), cells.max_cells, -1)
        starts, oracle = test_starts(config)
        tests = test_runs(trainer, config, starts, oracle)
        per_run = []
        for run in range(len(seeds)):
            mine = visits[run, : cells.run_cells(run)]
            values = values_of[run, : cells.run_cells(run)]
            per_run.append({"frames": trainer.run_frames[run], "visited_pairs": float((mine > 0).double().mean()),
                            "visited_cells": float((mine.sum(-1) > 0).double().mean()),
                            "positive_pairs": float((values > 0).double().mean()),
                            "committed_cells": float((values > 0).any(-1).double().mean()),
                            "caught": tests[run]["success_rate"],
                            "lost_loops": tests[run]["failures"]["lost_loop"],
                            "turn_loops": tests[run]["failures"]["turn_loop"]})  # fmt: skip
        rows.append({"lam": lam, **{k: figure_ci(k, (r[k] for r in per_run)) for k in per_run[0]}})
    result = {"benchmark": "early_coverage", "preset": args.preset, "initial_value": args.initial_value,
              "episodes": args.episodes, "seeds": list(seeds),
              "eval": {"starts": args.eval_starts, "seed": args.eval_seed}, "rows": rows}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
