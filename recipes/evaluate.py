"""Greedy tests of a finished run directory on a start set of your choice.

Every seed's checkpoint in ``--run``'s ``checkpoints/seed{s}.pt`` (written by
``recipes/state_map.py``) is rebuilt from the file alone
(:func:`~torchrl_stereonav.training.trainer_from_checkpoints`: env config, agent,
map, table; every seed joined into one trainer of runs) and tested greedily, all seeds in one
kernel call, as the recipe tests it, on ``--eval.starts`` starts
drawn with ``--eval.seed`` in the run's own task: a validation set, or a second
test set beside the recipe's own. Nothing is learned and no map changes. Writes
JSON to ``--out``: ``runs`` (one entry per seed: the test figures, the actions
of the caught tests, how the failed ones ended, and the map's cells), ``summary``
(mean and 95% interval over seeds), ``failures`` (the failed tests of all seeds
by how they ended: lost loops, turn loops, other), the start set and
``wall_seconds``. ``--paths N`` also draws the first seed's greedy paths from the
first N starts beside the oracle's shortest plans (``RUN/paths.png``), and
``--animate K`` writes test K of the first seed, the arena and both camera images
step by step, as ``RUN/test_K.gif``. ``--seeds`` tests some of the run's seeds only;
each seed's figures are also logged through ``--logger`` into ``RUN``
(experiment ``evaluate_N_S``).

    python recipes/evaluate.py --run runs/state_map --eval.starts 300 --eval.seed 7 --out runs/state_map/eval_7.json
    python recipes/evaluate.py --run runs/state_map --eval.starts 100 --eval.seed 2024 --paths 6 --animate 0
"""

from __future__ import annotations

import json
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

from tqdm import tqdm

from torchrl_stereonav.cli import check_logger, config_to_dict, parse_config, run_main, start_logger, write_json
from torchrl_stereonav.config import EvalConfig, ExperimentConfig, check_int
from torchrl_stereonav.experiment import test_runs, test_starts
from torchrl_stereonav.stats import headline, summarize, summary_line
from torchrl_stereonav.training import trainer_from_checkpoints

FIGURES = ("success_rate", "mean_steps", "steps_ratio_to_oracle", "spl", "cells")


@dataclass
class Tests:
    """The greedy tests (``--eval.*``, as in the training recipes; None: the run's own)."""

    starts: int = field(default=300, metadata={"help": "test starts"})
    seed: int = field(default=7, metadata={"help": "seed of the start set"})
    max_steps: int | None = field(default=None, metadata={"help": "step cap of a test (default: the run's)"})
    ties: str | None = field(default=None, metadata={"help": "tie-break of the tests: random or first "
                                                             "(default: the run's)"})

    def __post_init__(self) -> None:
        # EvalConfig's checks (None, the run's own tie rule, is checked as the default)
        EvalConfig(self.starts, self.seed, self.max_steps, "random" if self.ties is None else self.ties)


@dataclass
class Config:
    """Evaluation settings (each field is a command-line option)."""

    run: Path = field(default=Path("runs/state_map"), metadata={"help": "a finished run directory"})
    eval: Tests = field(default_factory=Tests)
    out: Path | None = field(default=None, metadata={"help": "JSON output (default: RUN/evaluate_N_S.json)"})
    paths: int = field(default=0, metadata={"help": "draw the first seed's greedy paths from the first N starts, "
                                                   "beside the oracle's, to RUN/paths.png (0: none)"})
    animate: int | None = field(default=None, metadata={"help": "write test K of the first seed (arena and both "
                                                                  "camera images, step by step) to RUN/test_K.gif"})
    seeds: tuple[int, ...] | None = field(default=None, metadata={"help": "the run's seeds to test, e.g. 0-7 "
                                                                        "(default: all of them)"})
    progress: bool = field(default=True, metadata={"help": "tqdm progress bar (reading the seeds' checkpoints)"})
    logger: str = field(default="csv", metadata={"help": "csv, tensorboard, wandb or mlflow: each seed's figures, "
                                                         "logged into RUN"})

    def __post_init__(self) -> None:
        if not isinstance(self.eval, Tests):
            raise TypeError(f"eval must be a Tests, got {type(self.eval).__name__}")
        if self.seeds is not None:
            self.seeds = tuple(self.seeds)
            if not self.seeds or len(set(self.seeds)) != len(self.seeds):
                raise ValueError(f"seeds must name distinct seeds of the run, got {self.seeds!r}")
        check_int("paths", self.paths, 0)
        if self.paths > self.eval.starts:
            raise ValueError(f"paths must be <= eval.starts ({self.eval.starts}), got {self.paths}")
        if self.animate is not None:
            check_int("animate", self.animate, 0)
            if self.animate >= self.eval.starts:
                raise ValueError(f"animate must be a test in [0, {self.eval.starts - 1}], got {self.animate}")


def run_config(run: Path) -> dict:
    """The run's config.json ({} when it has none)."""
    path = run / "config.json"
    return json.loads(path.read_text()) if path.exists() else {}


def checkpoints(run: Path, seeds: list[int]) -> list[tuple[int, Path]]:
    """``(seed, path)`` of every per-seed checkpoint of a finished run, by seed; ``seeds``
    (from its config.json) must all be there."""
    folder = run / "checkpoints"
    found = {}
    for path in folder.glob("seed*.pt"):
        match = re.fullmatch(r"seed(\d+)\.pt", path.name)
        if match:
            found[int(match.group(1))] = path
    if not found:
        raise ValueError(f"--run {str(run)!r} holds no checkpoints/seed{{s}}.pt: not a finished run directory "
                         "(recipes/state_map.py writes them at its end)")  # fmt: skip
    missing = [s for s in seeds if s not in found]
    if missing:
        raise ValueError(f"--run {str(run)!r} lacks the checkpoints of seeds {missing}: the run did not finish")
    return sorted(found.items())


def main(argv: list[str] | None = None) -> dict:
    config = parse_config(Config, argv, description=__doc__.splitlines()[0])
    check_logger(config.logger)
    started = time.perf_counter()
    saved = run_config(config.run)
    try:
        found = checkpoints(config.run, saved.get("seeds", []))
    except ValueError as error:
        sys.exit(f"evaluate.py: error: {error}")
    if config.seeds is not None:
        missing = sorted(set(config.seeds) - {seed for seed, _ in found})
        if missing:
            sys.exit(f"evaluate.py: error: --seeds {missing} are not seeds of the run in {config.run} "
                     f"(it has {[seed for seed, _ in found]})")  # fmt: skip
        found = [(seed, path) for seed, path in found if seed in config.seeds]
    out = config.out or config.run / f"evaluate_{config.eval.starts}_{config.eval.seed}.json"
    logger = start_logger(config.logger, config.run, f"evaluate_{config.eval.starts}_{config.eval.seed}")
    # The run's own test step cap unless one is given.
    max_steps = config.eval.max_steps if config.eval.max_steps is not None else saved.get("eval", {}).get("max_steps")
    ties = config.eval.ties if config.eval.ties is not None else saved.get("eval", {}).get("ties", "random")
    tests = EvalConfig(starts=config.eval.starts, seed=config.eval.seed, max_steps=max_steps, ties=ties)
    try:  # every seed's checkpoint, joined into one trainer of runs: all tested in one kernel call
        trainer = trainer_from_checkpoints(tqdm([path for _, path in found], disable=not config.progress,
                                                desc="checkpoints"))  # fmt: skip
    except ValueError as error:
        sys.exit(f"evaluate.py: error: {error}")
    seeds = tuple(seed for seed, _ in found)
    experiment = ExperimentConfig(seeds=seeds, env=trainer.base_env.config, agent=trainer.agent, eval=tests)
    starts, oracle = test_starts(experiment)  # one set for every seed (a run's task is the recipe's)
    runs = []
    for run, (seed, result) in enumerate(zip(seeds, test_runs(trainer, experiment, starts, oracle, return_actions=True))):
        actions = result.pop("actions")
        if run == 0 and (config.paths or config.animate is not None):  # the first seed's figures
            draw(config, trainer.base_env.config, starts, actions, seed, actions.shape[-1])
        cells = trainer.quantizer.map.run_cells(run)
        runs.append({"seed": seed, **{k: v for k, v in result.items() if k != "steps"}, "cells": cells,
                     "new_cells": cells - trainer.quantizer.map.initial_cells})  # fmt: skip
        for key in FIGURES:
            if runs[-1][key] is not None:
                logger.log_scalar(f"evaluate/{key}", float(runs[-1][key]), step=seed)
    results = {
        "run": str(config.run),
        "config": config_to_dict(config),
        "starts": config.eval.starts,
        "starts_seed": config.eval.seed,
        "max_steps": tests.max_steps,
        "ties": tests.ties,
        "oracle_mean_steps": float(oracle.double().mean()),
        "runs": runs,
        "summary": summarize(runs, (*FIGURES, "new_cells")),
        "wall_seconds": time.perf_counter() - started,
    }
    results["worst_seed_success_rate"] = min(r["success_rate"] for r in runs)
    results["failures"] = {kind: sum(r["failures"][kind] for r in runs) for kind in runs[0]["failures"]}
    write_json(out, results)
    logger.flush()
    print(summary_line(headline(results["summary"], runs, success="success_rate"), seeds=len(runs),
                       seconds=results["wall_seconds"]) + f" ({config.eval.starts} starts of seed {config.eval.seed}) -> {out}")  # fmt: skip
    return results


def draw(config: Config, env_config, starts, actions, seed: int, max_steps: int) -> None:
    """The first seed's greedy paths beside the oracle's (``--paths``) and one test as an
    animation (``--animate``), replayed through the env from the tests' actions."""
    import matplotlib

    matplotlib.use("Agg")
    from torchrl_stereonav.plotting import animate_test, plot_paths, save_figure
    from torchrl_stereonav.training import oracle_actions, replay

    target = env_config.target_position
    if config.paths:
        shown = starts[: config.paths]
        greedy = replay(env_config, shown, actions[: config.paths])
        oracle = replay(env_config, shown, oracle_actions(env_config, shown, max_steps))
        ax = plot_paths(env_config.arena_size, target, greedy["pose"], oracle["pose"], label=f"greedy policy, seed {seed}")
        ax.set_title(f"greedy tests of seed {seed} (solid) and the oracle's plans (dashed)", fontsize="small")
        save_figure(ax.figure, config.run / "paths.png")
    if config.animate is not None:
        k = config.animate
        path = replay(env_config.replace(max_episode_steps=max_steps), starts[k : k + 1], actions[k : k + 1],
                      from_pixels=True)[0]  # fmt: skip
        animate_test(env_config.arena_size, target, path, config.run / f"test_{k}.gif", title=f"seed {seed}, test {k}:")


if __name__ == "__main__":
    run_main(main)
