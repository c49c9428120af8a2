"""The baselines table of the reproduction issue: one sweep, the same seeds and tests.

Runs the Figure 6 recipe (``recipes/state_map.py``: 400 episodes, then 100 greedy
tests from the fixed starts of seed 2024) as a sweep over
``experiments/variants/baselines.json`` (the paper's exact settings, static
10 x 7 and 20 x 7 maps without splitting, count-based adaptive splitting as in
AdaQL with the paper's learner, the best preset from three start resolutions, and the
best_static preset with its neighbours),
tests every seed of every variant again on a second start set
(``recipes/evaluate.py``: 300 starts of seed 31337), and runs TorchRL's DQN on
the features (``recipes/dqn_features.py``) for the same seeds at the best and the
paper preset's mean numbers of environment steps (``--dqn-frames-of``). Writes, to ``--out``, each row's
figures on both start sets as the mean with a 95% interval over seeds (and on the
test set the IQM with its bootstrap interval), the worst seed, the cells and the
wall time, and to ``--figure`` the performance profile of every row's per-seed
caught fractions.

    python experiments/baselines.py --out results/baselines.json
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from recipes import dqn_features, evaluate, sweep  # noqa: E402
from torchrl_stereonav.cli import parse_config, parse_seeds, write_json  # noqa: E402
from torchrl_stereonav.plotting import plot_performance_profile, save_figure  # noqa: E402
from torchrl_stereonav.stats import mean_ci, summarize  # noqa: E402

FIGURES = {"eval_success_rate": "caught", "steps_ratio_to_oracle": "steps_ratio_to_oracle", "spl": "spl"}


@dataclass
class Config:
    """The baselines benchmark (each field is a command-line option)."""

    out: Path = field(default=Path("results/baselines.json"), metadata={"help": "JSON output"})
    sweep_out: Path = field(default=Path("runs/baselines"), metadata={"help": "the sweep's folder"})
    variants: Path = field(default=ROOT / "experiments" / "variants" / "baselines.json",
                           metadata={"help": "variants file"})  # fmt: skip
    seeds: str = field(default="0-31", metadata={"help": "run seeds, e.g. 0-31"})
    second_starts: int = field(default=300, metadata={"help": "starts of the second test set"})
    second_seed: int = field(default=31337, metadata={"help": "seed of the second test set"})
    dqn_seeds: str = field(default="0-31", metadata={"help": "DQN seeds ('none': no DQN row)"})
    dqn_frames_of: tuple[str, ...] = field(default=("best", "paper"), metadata={
        "help": "variants whose mean env steps a DQN row gets (the first: dqn_features; then dqn_features_<name>)"})
    figure: Path = field(default=ROOT / "docs" / "figures" / "baselines_profile.png",
                         metadata={"help": "the performance profile of the rows' caught fractions"})  # fmt: skip
    resume: bool = field(default=False, metadata={"help": "continue an interrupted sweep in --sweep-out"})
    overwrite: bool = field(default=False, metadata={"help": "replace what --sweep-out holds"})


def row(runs: list[dict], seconds: float, second: dict | None) -> dict:
    """A table row: test-set figures over seeds (mean and interval), the worst seed, cells,
    environment steps, wall time and, when tested, the second set's figures."""
    summary = summarize(runs, tuple(FIGURES))
    entry = {name: summary[key] for key, name in FIGURES.items()}
    entry["worst_seed_caught"] = min(r["eval_success_rate"] for r in runs)
    entry["per_seed_caught"] = [r["eval_success_rate"] for r in runs]
    for key in ("new_cells", "train_frames"):
        if all(key in r for r in runs):
            entry[key] = mean_ci(r[key] for r in runs)
    entry["seconds"] = seconds
    if second is not None:
        entry["second_set"] = {"caught": second["summary"]["success_rate"],
                               "steps_ratio_to_oracle": second["summary"]["steps_ratio_to_oracle"],
                               "spl": second["summary"]["spl"],
                               "worst_seed_caught": second["worst_seed_success_rate"]}  # fmt: skip
    return entry


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    seeds = parse_seeds(args.seeds)
    options = ["--recipe", "state_map", "--variants", str(args.variants), "--seeds", args.seeds,
               "--out", str(args.sweep_out), "--no-progress",
               *(["--resume"] if args.resume else []), *(["--overwrite"] if args.overwrite else [])]  # fmt: skip
    swept = sweep.main(options)
    table = {}
    for name, changes in swept["variants"].items():
        cells = [c for c in swept["cells"] if c["cell"].startswith(name + "/")]
        runs = [r for r in swept["rows"] if r["variant"] == name]
        # One cell per variant (the sweep's default chunk: every seed in one batch).
        (cell,) = cells
        second = evaluate.main(["--run", str(args.sweep_out / "cells" / cell["cell"]), "--eval.starts",
                                str(args.second_starts), "--eval.seed", str(args.second_seed), "--no-progress"])
        table[name] = {"changes": changes, **row(runs, cell["seconds"], second)}
    for k, budget_of in enumerate(args.dqn_frames_of if args.dqn_seeds != "none" else ()):
        if budget_of not in table:
            raise SystemExit(f"error: --dqn-frames-of {budget_of!r} is not a variant of {args.variants} "
                             f"({', '.join(table)})")  # fmt: skip
        name = "dqn_features" if k == 0 else f"dqn_features_{budget_of}"
        frames = round(table[budget_of]["train_frames"]["mean"])
        seeds_arg = [str(s) for s in parse_seeds(args.dqn_seeds)]
        result = dqn_features.main(["--out", str(args.sweep_out / name), "--seeds", *seeds_arg,
                                    "--frames", str(frames), "--no-progress", "--overwrite"])  # fmt: skip
        table[name] = {"changes": {"recipe": "dqn_features", "frames": frames, "budget_of": budget_of},
                       **row(result["runs"], result["wall_seconds"], None)}  # fmt: skip
    result = {"benchmark": "baselines", "sweep": str(args.sweep_out), "seeds": list(seeds),
              "test_set": {"starts": 100, "seed": 2024}, "second_set": {"starts": args.second_starts,
                                                                         "seed": args.second_seed},
              "wall_seconds": swept["wall_seconds"], "table": table}  # fmt: skip
    write_json(args.out, result)
    ax = plot_performance_profile({name: entry["per_seed_caught"] for name, entry in table.items()},
                                  xlabel="fraction of the greedy tests caught (a run's score)")  # fmt: skip
    ax.set_title(f"performance profiles over seeds {args.seeds} (test set: 100 starts of seed 2024)", fontsize="small")
    save_figure(ax.figure, args.figure)
    return result


if __name__ == "__main__":
    main()
