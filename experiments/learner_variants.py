"""Greedy-test quality of learner variants on the Figure 6 set-up, over seeds: a sweep.

A sweep (``recipes/sweep.py``) of the Figure 7 recipe with one resolution
(``segments=[10]``, the paper's 10 x 7 map) and test points after 10 and 400
episodes (the reproduction issue's two checkpoints), over the variants of
``--variants`` (default ``experiments/variants/presets.json``: AgentConfig
changes from the paper's settings; the ``n_x`` variants set ``segments`` instead, and a
variant whose preset starts from another ``n_x`` than 10 must give its ``segments``).
Every variant's seeds learn together as one batch of runs (B = 1) and every run is
tested greedily on the same 100 fixed starts. Writes the sweep folder (``--sweep-out``)
and, to ``--out``, each variant's figures after 10 and 400 episodes as the mean with a
95% interval over seeds, with the worst seed. A diagnostic for the reproduction work,
not a paper figure.

    python experiments/learner_variants.py --out results/learner_variants.json
    python experiments/learner_variants.py --variants experiments/variants/eight.json --engine ray --chunk 8
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from recipes import sweep  # noqa: E402
from torchrl_stereonav.cli import parse_config, parse_seeds, write_json  # noqa: E402
from torchrl_stereonav.config import PRESETS  # noqa: E402
from torchrl_stereonav.sweep import load_variants  # noqa: E402
from torchrl_stereonav.stats import figure_ci  # noqa: E402

FIGURES = ("success_rate", "mean_steps", "steps_ratio_to_oracle", "spl", "new_cells", "lost_loops", "turn_loops")


@dataclass
class Config:
    """The variants benchmark (each field is a command-line option)."""

    out: Path = field(default=Path("results/learner_variants.json"), metadata={"help": "JSON output"})
    sweep_out: Path = field(default=Path("runs/learner_variants"), metadata={"help": "the sweep's folder"})
    variants: Path = field(default=ROOT / "experiments" / "variants" / "presets.json",
                           metadata={"help": "variants file"})  # fmt: skip
    seeds: str = field(default="0-31", metadata={"help": "run seeds, e.g. 0-31"})
    checkpoints: tuple[int, ...] = field(default=(10, 400), metadata={"help": "episodes of the test points"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests per point"})
    eval_seed: int = field(default=2024, metadata={"help": "seed of the start set (7: the validation set)"})
    engine: str = field(default="inprocess", metadata={"help": "inprocess or ray"})
    chunk: int = field(default=0, metadata={"help": "seeds per sweep cell (0: all)"})
    num_cpus: int | None = field(default=None, metadata={"help": "CPUs of a local Ray cluster"})
    resume: bool = field(default=False, metadata={"help": "continue an interrupted sweep in --sweep-out"})
    overwrite: bool = field(default=False, metadata={"help": "replace what --sweep-out holds"})


def check_start(variants: dict) -> None:
    """Refuses a variant whose preset starts from another ``n_x`` than 10 and that gives no
    ``segments``: the common ``segments=[10]`` would replace the preset's start silently."""
    for name, overrides in variants.items():
        preset = overrides.get("preset", "paper")
        n_x = PRESETS[preset].n_x if preset in PRESETS else 10  # an unknown preset: the recipe names it
        if n_x != 10 and "segments" not in overrides:
            raise ValueError(f"variant {name!r}: preset {preset!r} starts from n_x={n_x}, and this benchmark runs "
                             f"segments=[10] unless the variant sets them: give \"segments\": [{n_x}] (its own "
                             "start) or [10]")  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    seeds = parse_seeds(args.seeds)
    check_start(load_variants(args.variants))
    options = ["--recipe", "initial_resolution", "--variants", str(args.variants), "--seeds", args.seeds,
               # One preset per cell: the paper's, unless a variant names its own.
               "--common", "preset=paper", "segments=[10]", f"episodes={list(args.checkpoints)}".replace(" ", ""),
               f"eval.starts={args.eval_starts}", f"eval.seed={args.eval_seed}",
               "--engine", args.engine, "--chunk", str(args.chunk), "--out", str(args.sweep_out), "--no-progress",
               *(["--num-cpus", str(args.num_cpus)] if args.num_cpus else []),
               *(["--resume"] if args.resume else []), *(["--overwrite"] if args.overwrite else [])]  # fmt: skip
    swept = sweep.main(options)
    rows = swept["rows"]
    variants = {}
    for name, changes in swept["variants"].items():
        runs = [{"seed": r["seed"],
                 **{f"after_{n}": {k: _at(r, k, n) for k in FIGURES} for n in args.checkpoints},
                 "ambiguous_triggers": _at(r, "ambiguous_triggers", args.checkpoints[-1]),
                 "loop_triggers": _at(r, "loop_triggers", args.checkpoints[-1])}
                for r in rows if r["variant"] == name]  # fmt: skip
        entry = {"changes": changes, "runs": runs,
                 "seconds": sum(c["seconds"] for c in swept["cells"] if c["cell"].startswith(name + "/"))}  # fmt: skip
        for n in args.checkpoints:
            at = [r[f"after_{n}"] for r in runs]
            entry[f"after_{n}"] = {
                **{k: figure_ci(k, (a[k] for a in at)) for k in FIGURES},
                "min_success_rate": min(a["success_rate"] for a in at),
                "max_steps_ratio_to_oracle": max(a["steps_ratio_to_oracle"] for a in at),
                "max_new_cells": max(a["new_cells"] for a in at),
            }
        variants[name] = entry
    result = {"benchmark": "learner_variants", "sweep": str(args.sweep_out), "engine": swept["engine"],
              "eval": {"starts": args.eval_starts, "seed": args.eval_seed},
              "checkpoints": list(args.checkpoints), "seeds": list(seeds), "wall_seconds": swept["wall_seconds"],
              "variants": variants}  # fmt: skip
    write_json(args.out, result)
    return result


def _at(row: dict, key: str, episodes: int):
    """A figure of an initial_resolution row at a test point (whatever the resolution)."""
    matches = [v for k, v in row.items() if k.startswith(f"{key}@") and k.endswith(f"x{episodes}")]
    if len(matches) != 1:
        raise KeyError(f"row of seed {row['seed']} has {len(matches)} entries {key}@*x{episodes}")
    return matches[0]


if __name__ == "__main__":
    main()
