"""Q(lambda) from a TorchRL Collector's batches, beside the project's own loop, over seeds.

The TorchRL way to train the table: a ``Collector`` steps the bare ``StereoNavEnv``
(batch ``[R, 1]``: one robot per seed, all seeds in one env) with the policy
``TensorDictSequential(CellLookup, TabularQ, PaperExploration)``
(:meth:`~torchrl_stereonav.tabular.TabularAgent.collector_policy`), and
:class:`~torchrl_stereonav.tabular.QLambdaLoss` (``agent.loss()``) learns from each ``[R, 1, T]`` batch:
the cells looked up in the current map, a' from each robot's next step (carried over
to the next batch), Watkins Q(lambda) with every robot's traces kept across batches,
and the split trigger. The same seeds also train through the project's own loop
(:class:`~torchrl_stereonav.training.OnlineTrainer`) for the same number of learning
steps, and both take the same greedy tests.

With ``--frames-per-robot 1`` (one step per batch) the two give bit-identical tables
and maps; with ``T`` steps per batch the collector's policy acts with a table up to
``T`` steps behind its own updates (the paper's learner is online), which is what the
comparison measures. ``results.json`` holds both loops' runs and summaries (mean, 95%
interval and IQM over seeds), and per figure the difference of the means (collector
minus own) with its 95% interval (:func:`~torchrl_stereonav.stats.difference_ci`) and
whether that interval holds 0 (``agree``: the same figure at the 95% level);
``comparison.png`` draws every seed.

    python recipes/collector_qlambda.py --out runs/collector_qlambda
    python recipes/collector_qlambda.py --preset paper --frames 20000 --out runs/collector_qlambda_paper
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.cli import TrainOptions, config_to_dict, run_main, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import ExperimentConfig, check_int  # noqa: E402
from torchrl_stereonav.envs import StereoNavEnv  # noqa: E402
from torchrl_stereonav.experiment import build_trainer, run_results, test_runs, test_starts  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.stats import BOUNDS, difference_ci, summarize, summary_line  # noqa: E402
from torchrl_stereonav.training import empty_records  # noqa: E402

COMPARED = ("eval_success_rate", "steps_ratio_to_oracle", "spl")
"""The greedy-test figures the two loops are compared on."""


@dataclass
class Config(ExperimentConfig, TrainOptions):
    """Collector + QLambdaLoss against the own loop (each field is a command-line option)."""

    seeds: tuple[int, ...] = field(default=tuple(range(8)), metadata={"help": "run seeds, e.g. 0-31"})
    preset: str = field(default="best", metadata={"help": "agent settings to start from: best, paper or best_static"})
    env: StereoNavConfig = field(default_factory=lambda: StereoNavConfig(column_features=False))
    out: Path = field(default=Path("runs/collector_qlambda"), metadata={"help": "output directory"})
    frames: int = field(default=7040, metadata={
        "help": "learning steps per seed, in both loops (400 episodes: 5,400-6,200 with best, "
                "6,200-7,600 with best_static)"})
    frames_per_robot: int = field(default=8, metadata={
        "help": "steps per robot in one collector batch (T; 1: bit-identical to the own loop)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("frames", self.frames, 1)
        check_int("frames_per_robot", self.frames_per_robot, 1)
        if self.frames % self.frames_per_robot:
            raise ValueError(f"frames ({self.frames}) must be a multiple of frames_per_robot "
                             f"({self.frames_per_robot}): both loops take the same learning steps")  # fmt: skip


def train_collector(config: Config, logger, progress: bool):
    """The components of a trainer of ``config``'s seeds, trained from Collector batches
    through :class:`QLambdaLoss`; returns the trainer (its counters are not the loop's)."""
    holder = build_trainer(config)  # its tabular agent learns; the trainer's tests and figures read it
    agent, runs = holder.tabular_agent, len(config.seeds)
    env = StereoNavEnv(config.env, batch_size=[runs, 1], seed=list(config.seeds))
    policy, loss = agent.collector_policy(env), agent.loss()
    batch_frames = runs * config.frames_per_robot
    collector = Collector(env, policy, frames_per_batch=batch_frames, total_frames=runs * config.frames,
                          auto_register_policy_transforms=False)  # fmt: skip
    try:
        for k, batch in enumerate(tqdm(collector, total=config.frames // config.frames_per_robot,
                                       disable=not progress, desc="collector: batches")):  # fmt: skip
            metrics = loss(batch)
            step = (k + 1) * config.frames_per_robot
            if k % 50 == 0:
                logger.log_scalar("collector/td_error", float(metrics["td_error"]), step=step)
                logger.log_scalar("collector/caught", int(batch["next", "terminated"].sum()), step=step)
                logger.log_scalar("collector/num_cells", sum(holder.quantizer.map.cells.tolist()) / runs, step=step)
    finally:
        collector.shutdown()
    loss.flush()  # the last step's update (its a' is unknown: traces cleared)
    return holder


def comparison_figure(own: list[dict], collected: list[dict], path: Path) -> None:
    """Each seed's caught share and steps over the oracle's, own loop against collector."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, key, label in ((axes[0], "eval_success_rate", "caught (greedy tests)"),
                           (axes[1], "steps_ratio_to_oracle", "steps / oracle")):  # fmt: skip
        x, y = [r[key] for r in own], [r[key] for r in collected]
        ax.scatter(x, y, color="tab:blue")
        low, high = min(x + y), max(x + y)
        ax.plot([low, high], [low, high], color="gray", linestyle="--", linewidth=1)
        ax.set_xlabel(f"own loop: {label}")
        ax.set_ylabel(f"Collector + QLambdaLoss: {label}")
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0],
                                        exp_name="collector_qlambda", resumable=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    starts, oracle = test_starts(config)
    figures = {}
    for name in ("own", "collector"):
        started = time.perf_counter()
        if name == "own":
            trainer = build_trainer(config)
            trainer.run(frames=config.frames)
        else:
            trainer = train_collector(config, logger, config.progress)
        seconds = time.perf_counter() - started
        runs = run_results(trainer, empty_records(), test_runs(trainer, config, starts, oracle))
        for row in runs:  # the collector path's trainer counted no frames: both took config.frames
            row["train_frames"] = config.frames
            del row["train_episodes"], row["train_success_rate_last_50"]
        figures[name] = {"runs": runs, "summary": summarize(runs, (*COMPARED, "new_cells")),
                         "train_seconds": seconds}  # fmt: skip
        for key in COMPARED:
            logger.log_scalar(f"{name}/eval/{key}", figures[name]["summary"][key]["mean"], step=config.frames)
    difference, agree = {}, {}
    for key in COMPARED:  # collector minus own: the same figure when the 95% interval holds 0
        difference[key] = difference_ci([r[key] for r in figures["collector"]["runs"]],
                                        [r[key] for r in figures["own"]["runs"]], bounds=BOUNDS.get(key))  # fmt: skip
        agree[key] = difference[key]["ci95_low"] <= 0.0 <= difference[key]["ci95_high"]
    if config.figures:
        comparison_figure(figures["own"]["runs"], figures["collector"]["runs"], config.out / "comparison.png")
    results = {**figures, "difference": difference, "agree": agree, "frames": config.frames, "frames_per_robot": config.frames_per_robot}
    write_json(config.out / "results.json", results)
    run_dir.complete()
    labels = {"eval_success_rate": ("caught", ".1%"), "steps_ratio_to_oracle": ("steps/oracle", ".2f"), "spl": ("SPL", ".2f")}
    line = {f"{name} {label}": (figures[name]["summary"].get(key), spec)
            for key, (label, spec) in labels.items() for name in ("own", "collector")}  # fmt: skip
    line |= {f"collector - own {label}": ({**difference[key], "mean": difference[key]["difference"]}, spec)
             for key, (label, spec) in labels.items()}  # fmt: skip
    seconds = sum(figures[name]["train_seconds"] for name in ("own", "collector"))
    same = ", ".join(labels[key][0] for key in COMPARED if agree[key]) or "none"
    print(summary_line(line, seeds=len(config.seeds), seconds=seconds) + f" (the same figure: {same})")
    return results


if __name__ == "__main__":
    run_main(main)
