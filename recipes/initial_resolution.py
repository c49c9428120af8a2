"""Figure 7: learning performance against the initial resolution of the map, over seeds.

x_left is cut uniformly with steps of 1, 32 and 106 px (320, 10 and 3 segments),
d' into the same 7 logarithmic regions. For every resolution, all seeds learn
together as one batch of runs for N episodes (N in 1, 2, 5, ..., 400,
cumulatively), and after each N every run takes the greedy tests from one
fixed, seeded start set (the same for every curve). Writes config.json,
results.json (``runs``: every seed's points; ``summary``: mean and 95% interval
over seeds per resolution and N; ``wall_seconds``), the TorchRL CSV logs and
initial_resolution.png and status.json to ``--out`` (resumable: see
``recipes/state_map.py``).

    python recipes/initial_resolution.py --out runs/initial_resolution
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torchrl_stereonav.cli import RunOptions, config_to_dict, exit_on_interrupt, start_run, write_json  # noqa: E402
from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.config import ExperimentConfig, check_int  # noqa: E402
from torchrl_stereonav.experiment import build_trainer, resumed_stage, test_runs, test_starts, train_episodes  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.stats import mean_ci  # noqa: E402


@dataclass
class Config(ExperimentConfig, RunOptions):
    """Figure 7 settings (each field is a command-line option; env/agent/eval ones dotted)."""

    seeds: tuple[int, ...] = field(default=tuple(range(32)), metadata={"help": "run seeds, e.g. 0-31"})
    # The learner reads only physical_state: the env leaves out the column entries (x_left,
    # x_right, pseudo_disparity, disparity), which TorchRL's step and reset pay for per entry.
    env: StereoNavConfig = field(default_factory=lambda: StereoNavConfig(column_features=False))
    out: Path = field(default=Path("runs/initial_resolution"), metadata={"help": "output directory"})
    segments: tuple[int, ...] = field(default=(320, 10, 3), metadata={"help": "x_left segments (agent.n_x)"})
    episodes: tuple[int, ...] = field(default=(1, 2, 5, 10, 20, 50, 100, 200, 400),
                                      metadata={"help": "learning episodes at each test point"})  # fmt: skip
    checkpoint_every: int = field(default=50, metadata={"help": "episodes between resume checkpoints"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("checkpoint_every", self.checkpoint_every, 1)
        if not self.segments or not self.episodes:
            raise ValueError("segments and episodes must each hold at least one value")
        for n_x in self.segments:  # each resolution must be a valid map of this image
            ExperimentConfig(seeds=self.seeds, env=self.env, agent=self.agent.replace(n_x=n_x), eval=self.eval)
        if len(set(self.segments)) != len(self.segments):
            raise ValueError(f"segments must not repeat, got {self.segments}")
        for n in self.episodes:
            check_int("episodes", n, 1)
        if list(self.episodes) != sorted(set(self.episodes)):
            raise ValueError(f"episodes must increase strictly (cumulative test points), got {self.episodes}")


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0],
                                        exp_name="initial_resolution")  # fmt: skip
    print(f"config: {config_to_dict(config)}" + (f" (resumed in {run_dir.path})" if run_dir.resumed else ""))
    started = time.perf_counter()
    starts, oracle = test_starts(config)
    oracle_mean = float(oracle.double().mean())

    def log_point(segments: int, seed: int, point: dict) -> None:
        logger.log_scalar(f"seed{seed}/eval/mean_steps_{segments}seg", point["mean_steps"], step=point["episodes"])

    # A resumed run: the finished resolutions and the current one's test points come
    # from the checkpoint (their logs are replayed); training goes on where it stopped.
    saved = run_dir.state["extra"] if run_dir.state is not None else {"runs": [], "summary": {}}
    runs, summary = saved["runs"], saved["summary"]
    for row in runs:
        for point in row["points"]:
            log_point(row["segments"], row["seed"], point)
    bar = tqdm(total=len(config.segments) * len(config.episodes), disable=not config.progress, desc="points")
    for segments in config.segments:
        if str(segments) in summary:  # finished before the interruption
            bar.update(len(config.episodes))
            continue
        stage = f"segments={segments}"
        run_config = dataclasses.replace(config, agent=config.agent.replace(n_x=segments))
        trainer = build_trainer(run_config)
        resumed = resumed_stage(run_dir, stage)
        points = resumed["extra"]["points"] if resumed is not None else [[] for _ in config.seeds]
        for seed, mine in zip(config.seeds, points):
            for point in mine:
                log_point(segments, seed, point)
        records: list[dict] = []
        for i, n in enumerate(config.episodes):
            if i < len(points[0]):  # tested before the interruption
                bar.update(1)
                continue
            train_episodes(trainer, n, run_dir, records, stage=stage, every=config.checkpoint_every,
                           extra=lambda: {"runs": runs, "summary": summary, "points": points})  # fmt: skip
            for run, test in enumerate(test_runs(trainer, run_config, starts, oracle)):
                cells, trigger = trainer.quantizer.map, trainer.trigger
                point = {"episodes": n, "mean_steps": test["mean_steps"], "success_rate": test["success_rate"],
                         "steps_ratio_to_oracle": test["steps_ratio_to_oracle"], "spl": test["spl"],
                         "num_cells": cells.run_cells(run), "new_cells": cells.run_cells(run) - cells.initial_cells,
                         "ambiguous_triggers": int(trigger.ambiguous_triggers[run]),
                         "loop_triggers": int(trigger.loop_triggers[run]), "frames": trainer.run_frames[run]}  # fmt: skip
                points[run].append(point)
                log_point(segments, config.seeds[run], point)
            bar.update(1)
        runs += [{"segments": segments, "seed": seed, "points": p} for seed, p in zip(config.seeds, points)]
        summary[str(segments)] = [
            {"episodes": n, **{key: mean_ci(p[i][key] for p in points)
                               for key in ("mean_steps", "success_rate", "spl", "num_cells")}}
            for i, n in enumerate(config.episodes)
        ]  # fmt: skip
    bar.close()

    fig, ax = plt.subplots(figsize=(7, 4.5))
    width = config.env.image_width
    for segments in config.segments:
        curve = [point["mean_steps"] for point in summary[str(segments)]]
        widths = {width * (i + 1) // segments - width * i // segments for i in range(segments)}
        step = f"{min(widths)}" if len(widths) == 1 else f"{min(widths)}-{max(widths)}"
        n_d = config.agent.n_d
        ax.plot(config.episodes, [c["mean"] for c in curve], marker="o",
                label=f"x step {step} px ({segments} x {n_d} = {n_d * segments} cells)")  # fmt: skip
        if len(config.seeds) > 1:
            ax.fill_between(config.episodes, [c["ci95_low"] for c in curve], [c["ci95_high"] for c in curve],
                            alpha=0.2)  # fmt: skip
    ax.axhline(oracle_mean, color="k", linestyle=":", label=f"oracle ({oracle_mean:.2f})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("learning episodes")
    ax.set_ylabel(f"mean steps of {config.eval.starts} greedy tests")
    ax.set_title(f"initial resolution, {len(config.seeds)} seeds, mean and 95% interval")
    ax.legend(fontsize="small")
    save_figure(fig, config.out / "initial_resolution.png")

    results = {
        "episodes": list(config.episodes),
        "segments": list(config.segments),
        "seeds": list(config.seeds),
        "oracle_mean_steps": oracle_mean,
        "summary": summary,
        "runs": runs,
        "wall_seconds": time.perf_counter() - started,
    }
    write_json(config.out / "results.json", results)
    run_dir.complete()
    final = {k: round(v[-1]["mean_steps"]["mean"], 1) for k, v in summary.items()}
    print(f"mean steps after {config.episodes[-1]} episodes: {final}; wall {results['wall_seconds']:.0f} s")
    return results


if __name__ == "__main__":
    with exit_on_interrupt():
        main()
