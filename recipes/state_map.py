"""Figure 6: the state map after 400 learning episodes from random starts, over seeds.

The paper's main experiment: a 10 x 7 static map (x_left uniform, d' logarithmic),
Watkins Q(lambda) with alpha 0.6, gamma 0.9, lambda 0.8, greedy with
probability 0.8, cells split on ambiguous states and action loops. ``--preset
paper`` runs exactly that; the default, ``--preset best``
(:data:`~torchrl_stereonav.config.BEST`), keeps the paper's exploration rule and
Q(lambda) values and changes what the measurements in docs/reproduction.md found to
matter: a 10 x 6 start (6 d' regions) whose cells are halved every 100 visits, among others
(``--preset best_static``: the same learner on the static 10 x 7 grid).
``--agent.*`` options apply on top of the preset. Every seed of
``--seeds`` is one run; all runs learn together as one batch (a run's results
depend only on its seed). After learning, every run takes the 100 greedy tests
from one fixed, seeded start set, compared with the oracle's fewest steps.
Writes config.json, results.json (``runs``: one entry per seed; ``summary``:
mean and 95% interval over seeds; ``wall_seconds``), the TorchRL CSV logs,
state_map.png (the first seed's map), learning_curve.png (mean over seeds) and
checkpoints/seed{s}.pt (each run alone: it loads into a trainer of that seed,
``StereoNavEnv(batch_size=[1, 1], seed=[s])``) and status.json to ``--out``.
A non-empty ``--out`` is refused unless ``--overwrite``. Training saves a resume
checkpoint at most every ``--checkpoint-seconds`` (checked every ``--checkpoint-every``
episodes) and on Ctrl-C; ``--resume``
finishes an interrupted run with the result of an uninterrupted one.

    python recipes/state_map.py --out runs/state_map
    python recipes/state_map.py --preset paper --seeds 0-31 --out runs/state_map_paper
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from torchrl_stereonav import ACTION_NAMES, StereoNavConfig  # noqa: E402
from torchrl_stereonav.cli import CheckpointOptions, config_to_dict, run_main, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import ExperimentConfig, check_int  # noqa: E402
from torchrl_stereonav.experiment import (  # noqa: E402
    SUMMARY_KEYS, build_trainer, run_results, test_runs, test_starts, train_episodes,
)  # fmt: skip
from torchrl_stereonav.plotting import plot_state_map, save_figure  # noqa: E402
from torchrl_stereonav.stats import headline, mean_ci, summarize, summary_line  # noqa: E402
from torchrl_stereonav.training import save_checkpoint  # noqa: E402


@dataclass
class Config(ExperimentConfig, CheckpointOptions):
    """Figure 6 settings (each field is a command-line option; env/agent/eval ones dotted)."""

    seeds: tuple[int, ...] = field(default=tuple(range(8)), metadata={"help": "run seeds, e.g. 0-63"})
    preset: str = field(default="best", metadata={"help": "agent settings to start from: best, paper or best_static"})
    # The learner reads only physical_state: the env leaves out the column entries (x_left,
    # x_right, pseudo_disparity, disparity), which TorchRL's step and reset pay for per entry.
    env: StereoNavConfig = field(default_factory=lambda: StereoNavConfig(column_features=False))
    out: Path = field(default=Path("runs/state_map"), metadata={"help": "output directory"})
    episodes: int = field(default=400, metadata={"help": "learning episodes per seed (paper: 400)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("episodes", self.episodes, 1)


def learning_curve(records: TensorDict, runs: int, path: Path) -> None:
    """Steps per learning episode: mean over seeds with a 95% band."""
    run_of, steps = records["run"], records["steps"]
    per_run = [steps[run_of == run].tolist() for run in range(runs)]  # in the records' order
    length = min(len(steps) for steps in per_run)
    stats = [mean_ci(steps[i] for steps in per_run) for i in range(length)]
    mean = [s["mean"] for s in stats]
    fig, ax = plt.subplots(figsize=(7, 4))
    x = list(range(1, length + 1))
    ax.plot(x, mean, color="tab:blue", label=f"mean of {runs} seeds")
    if runs > 1:
        ax.fill_between(x, [s["ci95_low"] for s in stats], [s["ci95_high"] for s in stats],
                        color="tab:blue", alpha=0.2, label="95% interval")  # fmt: skip
    ax.set_xlabel("learning episode")
    ax.set_ylabel("steps to catch (cap = truncated)")
    ax.set_yscale("log")
    ax.legend()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="state_map")
    print(f"config: {config_to_dict(config)}" + (f" (resumed in {run_dir.path})" if run_dir.resumed else ""))
    started = time.perf_counter()

    trainer = build_trainer(config, logger=logger)
    records = train_episodes(trainer, config.episodes, run_dir, every=config.checkpoint_every,
                             seconds=config.checkpoint_seconds, progress=config.progress)  # fmt: skip
    train_seconds = time.perf_counter() - started
    starts, oracle = test_starts(config)
    tests = test_runs(trainer, config, starts, oracle)
    runs = run_results(trainer, records, tests)
    summary = summarize(runs, SUMMARY_KEYS)
    for key, figure in summary.items():
        logger.log_scalar(f"eval/{key}", figure["mean"], step=config.episodes)

    if config.figures:  # the first seed's map; cells never updated (all values 0) are left unfilled
        table = trainer.q.values[0, : trainer.quantizer.map.run_cells(0)]
        greedy = torch.where((table == 0).all(dim=1), -1, table.argmax(dim=1))
        ax = plot_state_map(trainer.quantizer, greedy_action=greedy, action_names=ACTION_NAMES, run=0)
        ax.set_title(ax.get_title() + f" (seed {config.seeds[0]})")
        save_figure(ax.figure, config.out / "state_map.png")
        learning_curve(records, len(config.seeds), config.out / "learning_curve.png")
    state = trainer.state_dict()  # once; every seed's checkpoint is a slice of it
    for run, seed in enumerate(config.seeds):
        save_checkpoint(state, config.out / "checkpoints" / f"seed{seed}.pt", run=run)

    results = {
        "runs": runs,
        "summary": summary,
        "train_seconds": train_seconds,
        "wall_seconds": time.perf_counter() - started,
        "paper": {"initial_cells": 70, "new_cells": "about 15", "episodes": 400},
    }
    write_json(config.out / "results.json", results)
    run_dir.complete()
    print(summary_line({**headline(summary, runs), "new cells": (summary["new_cells"], ".1f")}, seeds=len(runs),
                       seconds=results["wall_seconds"]))  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
