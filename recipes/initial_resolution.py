"""Figure 7: learning performance against the initial resolution of the map, over seeds.

x_left is cut uniformly with steps of 1, 32 and 106 px (320, 10 and 3 segments),
d' into the same 7 logarithmic regions. For every resolution, all seeds learn
together as one batch of runs for N episodes (N in 1, 2, 5, ..., 400,
cumulatively), and after each N every run takes the greedy tests from one
fixed, seeded start set (the same for every curve). Writes config.json,
results.json (``runs``: every seed's points; ``summary``: mean and 95% interval
over seeds per resolution and N; ``wall_seconds``), the TorchRL CSV logs and
initial_resolution.png to ``--out``.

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

from torchrl_stereonav.cli import config_to_dict, start_run, write_json  # noqa: E402
from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.config import ExperimentConfig  # noqa: E402
from torchrl_stereonav.experiment import build_trainer, test_runs, test_starts  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.stats import mean_ci  # noqa: E402


@dataclass
class Config(ExperimentConfig):
    """Figure 7 settings (each field is a command-line option; env/agent/eval ones dotted)."""

    seeds: tuple[int, ...] = field(default=tuple(range(32)), metadata={"help": "run seeds, e.g. 0-31"})
    # The learner reads only physical_state: the env leaves out the column entries (x_left,
    # x_right, pseudo_disparity, disparity), which TorchRL's step and reset pay for per entry.
    env: StereoNavConfig = field(default_factory=lambda: StereoNavConfig(column_features=False))
    out: Path = field(default=Path("runs/initial_resolution"), metadata={"help": "output directory"})
    segments: tuple[int, ...] = field(default=(320, 10, 3), metadata={"help": "x_left segments (agent.n_x)"})
    episodes: tuple[int, ...] = field(default=(1, 2, 5, 10, 20, 50, 100, 200, 400),
                                      metadata={"help": "learning episodes at each test point"})  # fmt: skip
    progress: bool = field(default=True, metadata={"help": "tqdm progress bar"})


def main(argv: list[str] | None = None) -> dict:
    config, logger = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="initial_resolution")
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    starts, oracle = test_starts(config)
    oracle_mean = float(oracle.double().mean())

    runs, summary = [], {}
    bar = tqdm(total=len(config.segments) * len(config.episodes), disable=not config.progress, desc="points")
    for segments in config.segments:
        run_config = dataclasses.replace(config, agent=config.agent.replace(n_x=segments))
        trainer = build_trainer(run_config)
        points = [[] for _ in config.seeds]
        done = 0
        for n in config.episodes:
            trainer.run(episodes=n - done)
            done = n
            for run, test in enumerate(test_runs(trainer, run_config, starts, oracle)):
                point = {"episodes": n, "mean_steps": test["mean_steps"], "success_rate": test["success_rate"],
                         "spl": test["spl"], "num_cells": trainer.quantizer.map.run_cells(run),
                         "frames": trainer.run_frames[run]}  # fmt: skip
                points[run].append(point)
                logger.log_scalar(f"seed{config.seeds[run]}/eval/mean_steps_{segments}seg", point["mean_steps"],
                                  step=n)  # fmt: skip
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
    final = {k: round(v[-1]["mean_steps"]["mean"], 1) for k, v in summary.items()}
    print(f"mean steps after {config.episodes[-1]} episodes: {final}; wall {results['wall_seconds']:.0f} s")
    return results


if __name__ == "__main__":
    main()
