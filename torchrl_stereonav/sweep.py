"""Sweeps: variants x seeds of a recipe's experiment, in this process or on Ray, resumable.

A *variants file* (JSON) maps each variant's name to dotted config overrides of
the recipe, e.g. ``{"paper": {}, "lam0": {"agent.lam": 0, "agent.loop_window": null}}``
(on top of the recipe's preset; ``{"preset": "paper"}`` names one).
The sweep splits every variant's seeds into *cells* (``chunk`` seeds each; all of
them by default) and runs each cell as the recipe itself (``recipes/<name>.py``
with ``--seeds <chunk> --out <cell folder>`` and the overrides as options), so a
sweep computes exactly what the recipe computes. A run's results depend only on
its seed (runs are a batch dimension), so the per-seed rows are the same however
the seeds are chunked and whichever engine runs the cells (tested).

Engines: :class:`InProcessEngine` (no extra dependency: the cells run one after
another here, each variant's seeds as one batch) and :class:`RayEngine` (each cell
a Ray task, on a local Ray cluster or one joined with ``address``; ``pip install
-e ".[ray]"``). A sweep folder holds ``cells/<variant>/seeds_<a>-<b>/`` (each a
recipe run folder), ``rows.csv`` / ``rows.json`` (one row per variant and seed),
``summary.csv`` / ``summary.json`` (mean and 95% interval per variant) and
``sweep.png``. An interrupted sweep continues with ``--resume``: finished cells are
read back, interrupted ones resume from their own checkpoints.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

from torchrl_stereonav.rundir import exit_on_interrupt
from torchrl_stereonav.stats import figure_ci

__all__ = [
    "Cell", "InProcessEngine", "RayEngine", "cell_rows", "load_variants", "override_args", "plan_cells", "run_cell",
    "summarize_rows", "write_tables",
]  # fmt: skip

# What a row of each recipe is made of: its results.json -> one flat dict per seed.
ROW_BUILDERS: dict[str, Callable[[dict], list[dict]]] = {}
DEFAULT_METRICS = {
    "state_map": ("eval_success_rate", "steps_ratio_to_oracle", "spl", "new_cells"),
    "initial_resolution": ("success_rate", "steps_ratio_to_oracle", "spl", "new_cells"),
    "width_transfer": ("mean_steps", "success_rate"),
}


def _scalars(row: dict) -> dict:
    return {k: v for k, v in row.items() if isinstance(v, (int, float)) and not isinstance(v, bool) or v is None}


def _state_map_rows(results: dict) -> list[dict]:
    return [_scalars(run) for run in results["runs"]]


def _initial_resolution_rows(results: dict) -> list[dict]:
    rows: dict[int, dict] = {}
    several = len(results.get("presets", ())) > 1  # then the keys name the preset: best/10x400
    for run in results["runs"]:
        row = rows.setdefault(run["seed"], {"seed": run["seed"]})
        prefix = f"{run['preset']}/" if several else ""
        for point in run["points"]:
            for key, value in _scalars(point).items():
                if key != "episodes":
                    row[f"{key}@{prefix}{run['segments']}x{point['episodes']}"] = value
    return list(rows.values())


def _width_transfer_rows(results: dict) -> list[dict]:
    rows = []
    for run in results["runs"]:
        row = {"seed": run["seed"], "num_cells": run["num_cells"]}
        for width, modes in run["table"].items():
            for mode, figures in modes.items():
                row.update({f"{key}@{width}/{mode}": value for key, value in figures.items()})
        rows.append(row)
    return rows


ROW_BUILDERS.update(state_map=_state_map_rows, initial_resolution=_initial_resolution_rows,
                    width_transfer=_width_transfer_rows)  # fmt: skip


def load_variants(path: str | Path) -> dict[str, dict[str, Any]]:
    """The variants of a JSON file: ``{name: {dotted option: value}}``, checked."""
    try:
        variants = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"cannot read the variants file {str(path)!r}: {error}") from None
    if not isinstance(variants, dict) or not variants:
        raise ValueError(f"the variants file {str(path)!r} must map variant names to overrides, got {variants!r}")
    for name, overrides in variants.items():
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"variant name {name!r} must be a plain folder name")
        if not isinstance(overrides, dict) or not all(isinstance(k, str) and k for k in overrides):
            raise ValueError(f"variant {name!r} must map dotted option names to values, got {overrides!r}")
    return variants


def override_args(overrides: dict[str, Any]) -> list[str]:
    """Command-line options of dotted overrides (booleans as tyro's flags, None as ``None``).

    Examples:
        >>> override_args({"agent.lam": 0, "agent.split": False, "progress": True, "agent.loop_window": None,
        ...                "seeds": [0, 2]})
        ['--agent.lam', '0', '--agent.no-split', '--progress', '--agent.loop_window', 'None', '--seeds', '0', '2']
    """
    args: list[str] = []
    for key, value in overrides.items():
        if isinstance(value, bool):
            head, dot, leaf = key.rpartition(".")
            args.append(f"--{key}" if value else f"--{head}{dot}no-{leaf}")
            continue
        args.append(f"--{key}")
        if value is None:
            args.append("None")
        elif isinstance(value, (list, tuple)):
            args.extend(str(v) for v in value)
        else:
            args.append(str(value))
    return args


@dataclass(frozen=True)
class Cell:
    """One unit of work: a variant's chunk of seeds, run as the recipe in ``out``."""

    variant: str
    seeds: tuple[int, ...]
    args: tuple[str, ...]
    out: Path

    @property
    def name(self) -> str:
        return f"{self.variant}/{self.out.name}"


def plan_cells(variants: dict[str, dict], seeds: Sequence[int], *, chunk: int, out: Path,
               common: Sequence[str] = (), figures: bool = False) -> list[Cell]:  # fmt: skip
    """Every variant's seeds cut into chunks of ``chunk`` (0: all in one cell), in variant order.

    The cells run with ``--no-figures`` (the sweep draws its own summary) unless ``figures``."""
    seeds = tuple(seeds)
    size = len(seeds) if chunk == 0 else chunk
    cells = []
    for name, overrides in variants.items():
        for start in range(0, len(seeds), size):
            part = seeds[start : start + size]
            label = f"seeds_{part[0]}-{part[-1]}" if len(part) > 1 else f"seed_{part[0]}"
            args = (*common, *override_args(overrides), "--seeds", *map(str, part), "--no-progress",
                    *(() if figures else ("--no-figures",)))  # fmt: skip
            cells.append(Cell(name, part, args, out / "cells" / name / label))
    return cells


def _status(folder: Path) -> dict:
    try:
        return json.loads((folder / "status.json").read_text())
    except (OSError, ValueError):
        return {}


_SCRIPTS: dict[Path, Any] = {}


def run_script(path: str | Path, args: Sequence[str]) -> None:
    """Runs the recipe script at ``path`` with the command-line ``args`` in this process, as
    ``python path args`` does: its ``main(args)`` under
    :class:`~torchrl_stereonav.rundir.exit_on_interrupt`, so that it ends in a
    ``SystemExit`` as a process would (2 refused options, 130 Ctrl-C, 1 a full disk) or
    returns.

    The script is loaded once per process and kept (as the module ``_recipe_<name>``): a
    second run reuses its module and tyro's parse of its config's help, which would cost
    30-60 ms a run on a 2-core CPU. Recipes keep no state between runs in their modules.
    """
    module = load_script(path)
    with exit_on_interrupt():
        module.main(list(args))


def load_script(path: str | Path):
    """The recipe script at ``path`` as a module, loaded once per process (see :func:`run_script`)."""
    import importlib.util

    path = Path(path).resolve()
    module = _SCRIPTS.get(path)
    if module is None:
        spec = importlib.util.spec_from_file_location(f"_recipe_{path.stem}", path)
        if path.suffix != ".py" or not path.is_file() or spec is None or spec.loader is None:
            raise ValueError(f"path must name a recipe script (a .py file), got {str(path)!r}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses and tyro resolve its annotations there
        try:
            spec.loader.exec_module(module)
            if not callable(getattr(module, "main", None)):
                raise ValueError(f"path must name a recipe script with a main(argv) function, got {str(path)!r}")
        except BaseException:
            del sys.modules[spec.name]
            raise
        _SCRIPTS[path] = module
    return module


def run_cell(recipe: str | Path, cell: Cell) -> list[dict]:
    """Runs one cell as the recipe (in this process) and returns its per-seed rows.

    A cell finished before is read back; one interrupted before resumes from its
    checkpoint (``--resume``). The recipe's output goes to ``log.txt`` in the cell.
    """
    recipe = Path(recipe)
    status = _status(cell.out)
    if not status.get("complete"):
        args = [*cell.args, "--out", str(cell.out)]
        if status:
            args.append("--resume")
        elif cell.out.exists():
            args.append("--overwrite")  # a cell that never started its run: nothing to keep
        cell.out.parent.mkdir(parents=True, exist_ok=True)
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                run_script(recipe, args)
        except SystemExit as error:
            if error.code == 130:  # the recipe saved its checkpoint on Ctrl-C: the sweep stops too
                raise KeyboardInterrupt(f"cell {cell.name} interrupted; continue the sweep with --resume") from None
            if error.code not in (0, None):
                raise RuntimeError(f"cell {cell.name} failed (exit {error.code}): {log.getvalue()[-2000:]}") from None
        finally:
            if cell.out.exists():
                (cell.out / "log.txt").write_text(log.getvalue())
    return cell_rows(recipe.stem, cell)


def cell_rows(recipe: str, cell: Cell) -> list[dict]:
    """The per-seed rows of a finished cell, each with its ``variant`` and ``seed``."""
    results = json.loads((cell.out / "results.json").read_text())
    build = ROW_BUILDERS.get(recipe, _state_map_rows)
    rows = [{"variant": cell.variant, **row} for row in build(results)]
    if sorted(r["seed"] for r in rows) != sorted(cell.seeds):
        raise RuntimeError(f"cell {cell.name} holds seeds {[r['seed'] for r in rows]}, expected {list(cell.seeds)}")
    return rows


class InProcessEngine:
    """Runs the cells one after another in this process (no extra dependency)."""

    name = "inprocess"

    def map(self, recipe: Path, cells: Sequence[Cell]) -> Iterator[tuple[Cell, list[dict]]]:
        for cell in cells:
            yield cell, run_cell(recipe, cell)

    def close(self) -> None:
        pass


class RayEngine:
    """Runs every cell as a Ray task: on a local Ray cluster (``num_cpus`` CPUs; None: all),
    or on the cluster at ``address``. Its nodes need this package installed and the
    recipe at the same path (or a Ray ``runtime_env`` that provides both).

    Raises:
        ImportError: with the command that installs Ray, when it is missing.
    """

    name = "ray"

    def __init__(self, *, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ImportError(
                'the Ray engine needs Ray: pip install -e ".[ray]" (or pip install "ray>=2.9"); '
                "the in-process engine needs nothing"
            ) from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            options = {"address": address} if address else {"num_cpus": num_cpus}
            ray.init(include_dashboard=False, log_to_driver=False, **options)
        self._task = ray.remote(num_cpus=1)(run_cell)

    def map(self, recipe: Path, cells: Sequence[Cell]) -> Iterator[tuple[Cell, list[dict]]]:
        ray = self._ray
        pending = {self._task.remote(str(recipe), cell): cell for cell in cells}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()


def summarize_rows(rows: Sequence[dict], variants: Iterable[str]) -> list[dict]:
    """One row per variant: every numeric field's mean and 95% interval over its seeds."""
    summary = []
    for name in variants:
        mine = [r for r in rows if r["variant"] == name]
        keys = [k for k in mine[0] if k not in ("variant", "seed")] if mine else []
        row: dict[str, Any] = {"variant": name, "seeds": len(mine)}
        for key in keys:
            values = [r[key] for r in mine if isinstance(r.get(key), (int, float))]
            if len(values) == len(mine) and values:
                stats = figure_ci(key, values)
                row.update({key: stats["mean"], f"{key}_ci95_low": stats["ci95_low"],
                            f"{key}_ci95_high": stats["ci95_high"]})  # fmt: skip
        summary.append(row)
    return summary


def write_tables(folder: Path, rows: Sequence[dict], summary: Sequence[dict]) -> None:
    """``rows.csv`` / ``rows.json`` and ``summary.csv`` / ``summary.json`` in ``folder``."""
    from torchrl_stereonav._io import write_json

    for name, table in (("rows", rows), ("summary", summary)):
        write_json(folder / f"{name}.json", {name: list(table)})
        columns: list[str] = []
        for row in table:
            columns += [k for k in row if k not in columns]
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(table)
        (folder / f"{name}.csv").write_text(text.getvalue())


def plot_summary(summary: Sequence[dict], metrics: Sequence[str], title: str):
    """Bars of each metric per variant with their 95% intervals (a matplotlib figure)."""
    import matplotlib.pyplot as plt

    metrics = [m for m in metrics if all(m in row for row in summary)]
    fig, axes = plt.subplots(1, max(1, len(metrics)), figsize=(3.2 * max(1, len(metrics)), 0.45 * len(summary) + 1.6),
                             sharey=True, squeeze=False)  # fmt: skip
    names = [row["variant"] for row in summary]
    for ax, metric in zip(axes[0], metrics):
        means = [row[metric] for row in summary]
        low = [row[metric] - (row[f"{metric}_ci95_low"] if row[f"{metric}_ci95_low"] is not None else row[metric])
               for row in summary]  # fmt: skip
        high = [(row[f"{metric}_ci95_high"] if row[f"{metric}_ci95_high"] is not None else row[metric]) - row[metric]
                for row in summary]  # fmt: skip
        ax.barh(range(len(names)), means, xerr=[low, high], capsize=2, color="tab:blue", alpha=0.7)
        ax.set_title(metric, fontsize="small")
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(range(len(names)), names, fontsize="small")
    axes[0][0].invert_yaxis()
    fig.suptitle(title, fontsize="small")
    fig.tight_layout()
    return fig
