"""Sweep a recipe over variants x seeds, in this process or on Ray (torchrl_stereonav.sweep).

``--variants FILE`` (JSON) maps each variant's name to dotted overrides of the
recipe's options, e.g. ``{"paper": {"preset": "paper"}, "lam0": {"agent.lam": 0}}``
(on top of the recipe's preset: state_map's default is the best one); ``--common``
adds ``key=value`` options to every variant (``--common episodes=100``; values are
JSON where they parse: ``episodes=[10,400]``). Each
variant's seeds run in cells of ``--chunk`` seeds (0: all of them, one batch) as the
recipe itself, so every per-seed row is what the recipe gives for that seed.
``--engine ray`` makes each cell a Ray task (a local cluster of ``--num-cpus``, or
``--address`` to join one). Writes, to ``--out``: rows.csv / rows.json (one row per
variant and seed), summary.csv / summary.json (mean and 95% interval per variant),
sweep.png, sweep.json (timings), and cells/ (every cell's recipe folder; the cells
draw no figures unless ``--cell-figures``). ``--resume`` continues an interrupted sweep:
finished cells are not rerun.

    python recipes/sweep.py --variants experiments/variants/baselines.json --seeds 0-31 --out runs/sweep
    python recipes/sweep.py --recipe initial_resolution --variants FILE --common segments=10 --engine ray
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

from tqdm import tqdm  # noqa: E402

from torchrl_stereonav.cli import RunOptions, config_to_dict, parse_config, run_main, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import check_int  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.stats import summary_line  # noqa: E402
from torchrl_stereonav.sweep import (  # noqa: E402
    DEFAULT_METRICS, InProcessEngine, RayEngine, load_variants, override_args, plan_cells, plot_summary,
    summarize_rows, write_tables,
)  # fmt: skip

RECIPES = Path(__file__).resolve().parent
ENGINES = ("inprocess", "ray")


@dataclass
class Config(RunOptions):
    """Sweep settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/sweep"), metadata={"help": "output directory"})
    recipe: str = field(default="state_map", metadata={"help": "the recipe to sweep (a recipes/ script)"})
    variants: Path = field(default=Path(""), metadata={"help": "JSON: variant name -> dotted overrides"})
    seeds: tuple[int, ...] = field(default=tuple(range(32)), metadata={"help": "run seeds, e.g. 0-31"})
    common: tuple[str, ...] = field(default=(), metadata={"help": "key=value options of every variant"})
    engine: str = field(default="inprocess", metadata={"help": "inprocess or ray"})
    chunk: int = field(default=0, metadata={"help": "seeds per cell (0: all seeds of a variant in one)"})
    address: str | None = field(default=None, metadata={"help": "Ray cluster to join (default: a local one)"})
    num_cpus: int | None = field(default=None, metadata={"help": "CPUs of the local Ray cluster (default: all)"})
    metrics: tuple[str, ...] = field(default=(), metadata={"help": "summary fields to plot (default: the recipe's)"})
    cell_figures: bool = field(default=False, metadata={"help": "each cell draws its recipe's figures too "
                                                                "(default: --no-figures; the sweep draws sweep.png)"})

    def __post_init__(self) -> None:
        if not (RECIPES / f"{self.recipe}.py").is_file() or self.recipe == "sweep":
            raise ValueError(f"recipe must name a script of {RECIPES} (e.g. state_map), got {self.recipe!r}")
        if self.engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {self.engine!r}")
        check_int("chunk", self.chunk, 0)
        if self.engine == "ray" and importlib.util.find_spec("ray") is None:
            raise ValueError('engine ray needs Ray: pip install -e ".[ray]" (the inprocess engine needs nothing)')
        if self.num_cpus is not None:
            check_int("num_cpus", self.num_cpus, 1)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be at least one, none repeated, got {self.seeds}")
        if not str(self.variants) or str(self.variants) == ".":
            raise ValueError("variants must name a JSON file of variants (see the recipe's docstring)")
        load_variants(self.variants)
        for item in self.common:
            if "=" not in item:
                raise ValueError(f"common options are key=value, got {item!r}")

    def common_args(self) -> list[str]:
        """The ``--common`` options; a value is read as JSON where it parses (``episodes=[10,400]``)."""
        pairs = {}
        for item in self.common:
            key, value = item.split("=", 1)
            try:
                pairs[key] = json.loads(value)
            except ValueError:
                pairs[key] = value
        return override_args(pairs)


def check_cells(config: Config, variants: dict) -> None:
    """Every variant's options, parsed by the recipe's own config before anything runs."""
    name = f"_sweep_recipe_{config.recipe}"
    spec = importlib.util.spec_from_file_location(name, RECIPES / f"{config.recipe}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # so that its config's type hints resolve
    spec.loader.exec_module(module)
    recipe = vars(module)
    for name, overrides in variants.items():
        args = [*config.common_args(), *override_args(overrides), "--seeds", *map(str, config.seeds)]
        try:
            parse_config(recipe["Config"], args)
        except SystemExit:
            raise SystemExit(f"error: variant {name!r}: its options {args} are refused by {config.recipe}.py "
                             "(the message above says why)") from None  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    config = parse_config(Config, argv, description=__doc__.splitlines()[0])
    variants = load_variants(config.variants)
    check_cells(config, variants)
    engine = RayEngine(address=config.address, num_cpus=config.num_cpus) if config.engine == "ray" else InProcessEngine()
    try:
        config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="sweep",
                                            keep_on_resume=True)  # fmt: skip
        print(f"config: {config_to_dict(config)}")
        started = time.perf_counter()
        cells = plan_cells(variants, config.seeds, chunk=config.chunk, out=run_dir.path, common=config.common_args(),
                           figures=config.cell_figures)  # fmt: skip
        rows, timings = [], []
        bar = tqdm(total=len(cells), disable=not config.progress, desc=f"cells ({engine.name})")
        try:
            for cell, cell_rows in engine.map(RECIPES / f"{config.recipe}.py", cells):
                rows += cell_rows
                seconds = read_seconds(cell.out)
                timings.append({"cell": cell.name, "seeds": len(cell.seeds), "seconds": seconds})
                logger.log_scalar(f"cells/{cell.variant}/seconds", seconds, step=len(timings))
                bar.update(1)
        except KeyboardInterrupt:
            run_dir.interrupted()  # finished cells stay; --resume reads them back
            raise
        finally:
            bar.close()
    finally:
        engine.close()
    order = {name: i for i, name in enumerate(variants)}
    rows.sort(key=lambda r: (order[r["variant"]], config.seeds.index(r["seed"])))
    summary = summarize_rows(rows, variants)
    write_tables(run_dir.path, rows, summary)
    metrics = config.metrics or DEFAULT_METRICS.get(config.recipe, ())
    if config.figures:
        fig = plot_summary(summary, metrics, f"{config.recipe}: {len(config.seeds)} seeds per variant, mean and 95%")
        save_figure(fig, run_dir.path / "sweep.png")
    results = {
        "recipe": config.recipe,
        "engine": engine.name,
        "variants": variants,
        "seeds": list(config.seeds),
        "cells": sorted(timings, key=lambda t: t["cell"]),
        "wall_seconds": time.perf_counter() - started,
    }
    write_json(run_dir.path / "sweep.json", results)
    run_dir.complete()
    print(summary_line({"cells": (len(cells), "d"), "rows": (len(rows), "d")}, seeds=len(config.seeds),
                       seconds=results["wall_seconds"]) + f" ({engine.name})")  # fmt: skip
    return {**results, "rows": rows, "summary": summary}


def read_seconds(folder: Path) -> float:
    """A cell's recipe wall time (from its results.json)."""
    return float(json.loads((folder / "results.json").read_text()).get("wall_seconds", float("nan")))


if __name__ == "__main__":
    run_main(main)
