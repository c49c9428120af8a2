"""Figure 7: learning performance against the initial resolution of the map, over seeds.

x_left is cut uniformly with steps of 1, 32 and 106 px (320, 10 and 3 segments),
d' into each preset's logarithmic regions (7; ``best``: 6). For every agent preset (``paper``, ``best``
and ``best_static``; ``--preset X`` runs one) and every resolution, all seeds learn
together as one batch of runs for N episodes (N in 1, 2, 5, ..., 400,
cumulatively), and after each N every run takes the greedy tests from one
fixed, seeded start set (the same for every curve). ``--agent.*`` options apply
on top of every preset: each runs ``PRESETS[p].replace(...)`` with the fields
in which the options change the paper's preset (``--preset``'s, when given).
Writes config.json, results.json (``presets``; ``runs``: every preset's, seed's
and resolution's points; ``summary[preset][segments]``: mean and 95% interval
over seeds per N; ``wall_seconds``), the TorchRL CSV logs and
initial_resolution.png and status.json to ``--out`` (resumable: see
``recipes/state_map.py``).

    python recipes/initial_resolution.py --out runs/initial_resolution
    python recipes/initial_resolution.py --preset paper --seeds 0-4 --out runs/figure7_paper
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torchrl_stereonav.cli import CheckpointOptions, config_to_dict, run_main, start_run, write_json  # noqa: E402
from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.config import PRESETS, AgentConfig, ExperimentConfig, check_int  # noqa: E402
from torchrl_stereonav.experiment import build_trainer, resumed_stage, test_runs, test_starts, train_episodes  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.stats import figure_ci, summary_line  # noqa: E402


@dataclass
class Config(ExperimentConfig, CheckpointOptions):
    """Figure 7 settings (each field is a command-line option; env/agent/eval ones dotted)."""

    seeds: tuple[int, ...] = field(default=tuple(range(32)), metadata={"help": "run seeds, e.g. 0-31"})
    preset: str | None = field(default=None, metadata={"help": "one agent preset, paper, best or best_static (default: all three)"})
    # The learner reads only physical_state: the env leaves out the column entries (x_left,
    # x_right, pseudo_disparity, disparity), which TorchRL's step and reset pay for per entry.
    env: StereoNavConfig = field(default_factory=lambda: StereoNavConfig(column_features=False))
    out: Path = field(default=Path("runs/initial_resolution"), metadata={"help": "output directory"})
    segments: tuple[int, ...] = field(default=(320, 10, 3), metadata={"help": "x_left segments (agent.n_x)"})
    episodes: tuple[int, ...] = field(default=(1, 2, 5, 10, 20, 50, 100, 200, 400),
                                      metadata={"help": "learning episodes at each test point"})  # fmt: skip

    def __post_init__(self) -> None:
        both = self.preset is None
        if both:  # the --agent.* options are read against the paper's preset
            self.preset = "paper"
        super().__post_init__()
        if both:
            self.preset = None
        if not self.segments or not self.episodes:
            raise ValueError("segments and episodes must each hold at least one value")
        # segments set n_x: another agent.n_x would be overridden silently (a run's own config,
        # below, holds its one resolution in both).
        if self.agent.n_x != PRESETS[self.preset or "paper"].n_x and tuple(self.segments) != (self.agent.n_x,):
            raise ValueError(f"agent.n_x is set by segments in this recipe, got agent.n_x={self.agent.n_x}: "
                             f"use --segments {self.agent.n_x}")  # fmt: skip
        for agent in self.agents().values():
            for n_x in self.segments:  # each resolution must be a valid map of this image
                ExperimentConfig(seeds=self.seeds, env=self.env, agent=agent.replace(n_x=n_x), eval=self.eval)
        if len(set(self.segments)) != len(self.segments):
            raise ValueError(f"segments must not repeat, got {self.segments}")
        for n in self.episodes:
            check_int("episodes", n, 1)
        if list(self.episodes) != sorted(set(self.episodes)):
            raise ValueError(f"episodes must increase strictly (cumulative test points), got {self.episodes}")

    def agents(self) -> dict[str, AgentConfig]:
        """The agent of each preset to run: the preset with the fields in which ``agent``
        differs from its base preset (``preset``, or the paper's)."""
        base = PRESETS[self.preset or "paper"]
        changes = {f.name: getattr(self.agent, f.name) for f in dataclasses.fields(AgentConfig)
                   if getattr(self.agent, f.name) != getattr(base, f.name)}  # fmt: skip
        names = [self.preset] if self.preset is not None else list(PRESETS)
        return {name: PRESETS[name].replace(**changes) for name in names}


def figure(config: Config, agents: dict, curves: list, summary: dict, oracle_mean: float) -> None:
    """Mean greedy-test steps against learning episodes, one curve per preset and start
    resolution, with 95% bands and the oracle's mean (``initial_resolution.png``)."""
    fig, ax = plt.subplots(figsize=(11, 5))
    fig.subplots_adjust(left=0.07, right=0.62)  # the legend to the right of the curves, not over them
    width = config.env.image_width
    for name, segments in curves:
        curve = [point["mean_steps"] for point in summary[name][str(segments)]]
        widths = {width * (i + 1) // segments - width * i // segments for i in range(segments)}
        step = f"{min(widths)}" if len(widths) == 1 else f"{min(widths)}-{max(widths)}"
        n_d = agents[name].n_d
        color = f"C{config.segments.index(segments)}"
        style = ("-", "--", ":", "-.")[list(agents).index(name) % 4]
        ax.plot(config.episodes, [c["mean"] for c in curve], marker="o", color=color, linestyle=style,
                label=f"{name}: x step {step} px ({segments} x {n_d} = {n_d * segments} cells)")  # fmt: skip
        if len(config.seeds) > 1:
            ax.fill_between(config.episodes, [c["ci95_low"] for c in curve], [c["ci95_high"] for c in curve],
                            color=color, alpha=0.15)  # fmt: skip
    ax.axhline(oracle_mean, color="k", linestyle=":", label=f"oracle ({oracle_mean:.2f})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("learning episodes")
    ax.set_ylabel(f"mean steps of {config.eval.starts} greedy tests")
    ax.set_title(f"initial resolution, {len(config.seeds)} seeds, mean and 95% interval")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    save_figure(fig, config.out / "initial_resolution.png")


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0],
                                        exp_name="initial_resolution")  # fmt: skip
    print(f"config: {config_to_dict(config)}" + (f" (resumed in {run_dir.path})" if run_dir.resumed else ""))
    started = time.perf_counter()
    starts, oracle = test_starts(config)
    oracle_mean = float(oracle.double().mean())

    def log_point(preset: str, segments: int, seed: int, point: dict) -> None:
        logger.log_scalar(f"{preset}/seed{seed}/eval/mean_steps_{segments}seg", point["mean_steps"],
                          step=point["episodes"])  # fmt: skip

    # A resumed run: the finished resolutions and the current one's test points come
    # from the checkpoint (their logs are replayed); training goes on where it stopped.
    agents = config.agents()
    saved = run_dir.state["extra"] if run_dir.state is not None else {"runs": [], "summary": {}}
    runs, summary = saved["runs"], saved["summary"]
    for row in runs:
        for point in row["points"]:
            log_point(row["preset"], row["segments"], row["seed"], point)
    curves = [(name, segments) for name in agents for segments in config.segments]
    bar = tqdm(total=len(curves) * len(config.episodes), disable=not config.progress, desc="points")
    for name, segments in curves:
        if str(segments) in summary.get(name, {}):  # finished before the interruption
            bar.update(len(config.episodes))
            continue
        stage = f"{name}/segments={segments}"
        run_config = dataclasses.replace(config, agent=agents[name].replace(n_x=segments), segments=(segments,))
        trainer = build_trainer(run_config)
        resumed = resumed_stage(run_dir, stage)
        points = resumed["extra"]["points"] if resumed is not None else [[] for _ in config.seeds]
        for seed, mine in zip(config.seeds, points):
            for point in mine:
                log_point(name, segments, seed, point)
        records = None  # the curve's records so far
        for i, n in enumerate(config.episodes):
            if i < len(points[0]):  # tested before the interruption
                bar.update(1)
                continue
            records = train_episodes(trainer, n, run_dir, records, stage=stage, every=config.checkpoint_every,
                                     seconds=config.checkpoint_seconds, extra=lambda: {"runs": runs, "summary": summary, "points": points})  # fmt: skip
            for run, test in enumerate(test_runs(trainer, run_config, starts, oracle)):
                cells, trigger = trainer.quantizer.map, trainer.trigger
                point = {"episodes": n, "mean_steps": test["mean_steps"], "success_rate": test["success_rate"],
                         "steps_ratio_to_oracle": test["steps_ratio_to_oracle"], "spl": test["spl"],
                         "lost_loops": test["failures"]["lost_loop"], "turn_loops": test["failures"]["turn_loop"],
                         "num_cells": cells.run_cells(run), "new_cells": cells.run_cells(run) - cells.initial_cells,
                         "ambiguous_triggers": int(trigger.ambiguous_triggers[run]),
                         "loop_triggers": int(trigger.loop_triggers[run]),
                         "frames": trainer.run_frames[run]}  # fmt: skip
                points[run].append(point)
                log_point(name, segments, config.seeds[run], point)
            bar.update(1)
        runs += [{"preset": name, "segments": segments, "seed": seed, "points": p}
                 for seed, p in zip(config.seeds, points)]  # fmt: skip
        summary.setdefault(name, {})[str(segments)] = [
            {"episodes": n, **{key: figure_ci(key, (p[i][key] for p in points))
                               for key in ("mean_steps", "success_rate", "spl", "num_cells")}}
            for i, n in enumerate(config.episodes)
        ]  # fmt: skip
    bar.close()

    if config.figures:
        figure(config, agents, curves, summary, oracle_mean)

    results = {
        "presets": {name: dataclasses.asdict(agent) for name, agent in agents.items()},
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
    final = {f"{name} {k}x": (v[-1]["mean_steps"], ".1f") for name, by_segments in summary.items()
             for k, v in by_segments.items()}  # fmt: skip
    print(summary_line(final, seeds=len(config.seeds), seconds=results["wall_seconds"])
          + f" (mean steps after {config.episodes[-1]} episodes; preset, x segments)")  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
