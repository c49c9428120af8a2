"""Figure 7: learning performance against the initial resolution of the map.

x_left is cut uniformly with steps of 1, 32 and 106 px (320, 10 and 3 segments),
d' into the same 7 logarithmic regions. For every resolution and seed the agent
learns for N episodes (N in 1, 2, 5, ..., 400, cumulatively), and after each N the
mean steps of the greedy tests from one fixed, seeded start set (the same for every
curve) are measured. Independent (resolution, seed) runs go to ``--workers``
processes: each run is the paper's single-robot learner, unchanged. Writes
config.json, results.json (every point), the TorchRL CSV logs and
initial_resolution.png to ``--out``.

    python recipes/initial_resolution.py --out runs/initial_resolution
"""

from __future__ import annotations

import math
import multiprocessing
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, start_run, write_json  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.oracle import plan  # noqa: E402
from torchrl_stereonav.training import AgentConfig, OnlineTrainer, evaluate, evaluation_starts  # noqa: E402


@dataclass
class Config:
    """Figure 7 settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/initial_resolution"), metadata={"help": "output directory"})
    segments: tuple[int, ...] = field(default=(320, 10, 3), metadata={"help": "x_left segments"})
    episodes: tuple[int, ...] = field(default=(1, 2, 5, 10, 20, 50, 100, 200, 400),
                                      metadata={"help": "learning episodes at each test point"})  # fmt: skip
    seeds: tuple[int, ...] = field(default=(0, 1, 2, 3, 4), metadata={"help": "learning seeds"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests per point (paper: 100)"})
    eval_seed: int = field(default=2024, metadata={"help": "seed of the fixed test starts"})
    max_episode_steps: int = field(default=200, metadata={"help": "episode / test step cap"})
    workers: int = field(default=2, metadata={"help": "processes for independent runs (1: in process)"})
    progress: bool = field(default=True, metadata={"help": "tqdm progress bar"})


def one_run(args: tuple) -> dict:
    segments, seed, episodes, starts, oracle, max_steps = args
    if multiprocessing.parent_process() is not None:  # a worker: leave the other core alone
        torch.set_num_threads(1)
    trainer = OnlineTrainer(StereoNavEnv(seed=seed, max_episode_steps=max_steps), AgentConfig(n_x=segments))
    points, done = [], 0
    for n in episodes:
        trainer.run(episodes=n - done)
        done = n
        result = evaluate(trainer.base_env.config, trainer.quantizer, trainer.q, starts, oracle_steps=oracle)
        points.append({
            "episodes": n, "mean_steps": result["mean_steps"], "success_rate": result["success_rate"],
            "num_cells": trainer.quantizer.num_cells, "frames": trainer.frames,
        })  # fmt: skip
    return {"segments": segments, "seed": seed, "points": points}


def main(argv: list[str] | None = None) -> dict:
    config, logger = start_run(
        Config, argv, description=__doc__.splitlines()[0], exp_name="initial_resolution"
    )
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()

    env_config = StereoNavEnv(max_episode_steps=config.max_episode_steps).config
    starts = evaluation_starts(env_config, config.eval_starts, config.eval_seed)
    oracle = plan(env_config, starts["pose"], starts["target_position"]).steps
    jobs = [(s, seed, list(config.episodes), starts, oracle, config.max_episode_steps)
            for s in config.segments for seed in config.seeds]  # fmt: skip
    runs = []
    pool = multiprocessing.get_context("spawn").Pool(config.workers) if config.workers > 1 else None
    results_iter = pool.imap(one_run, jobs) if pool is not None else map(one_run, jobs)
    for run in tqdm(results_iter, total=len(jobs), disable=not config.progress, desc="runs"):
        runs.append(run)
        for p in run["points"]:
            logger.log_scalar(f"eval/mean_steps_{run['segments']}seg_seed{run['seed']}", p["mean_steps"],
                              step=p["episodes"])  # fmt: skip
    if pool is not None:
        pool.close()
        pool.join()

    curves = {}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for segments in config.segments:
        table = torch.tensor([[p["mean_steps"] for p in r["points"]] for r in runs if r["segments"] == segments])
        mean = table.mean(0)
        half = 1.96 * table.std(0) / math.sqrt(table.shape[0]) if table.shape[0] > 1 else torch.zeros_like(mean)
        widths = {env_config.image_width * (i + 1) // segments - env_config.image_width * i // segments
                  for i in range(segments)}  # fmt: skip
        step = f"{min(widths)}" if len(widths) == 1 else f"{min(widths)}-{max(widths)}"
        label = f"x step {step} px ({segments} x 7 = {7 * segments} cells)"
        ax.plot(config.episodes, mean.tolist(), marker="o", label=label)
        ax.fill_between(config.episodes, (mean - half).tolist(), (mean + half).tolist(), alpha=0.2)
        curves[str(segments)] = {"mean_steps": mean.tolist(), "ci95_half_width": half.tolist(),
                                 "per_seed": table.tolist()}  # fmt: skip
    oracle_mean = float(oracle.double().mean())
    ax.axhline(oracle_mean, color="k", linestyle=":", label=f"oracle ({oracle_mean:.2f})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("learning episodes")
    ax.set_ylabel(f"mean steps of {config.eval_starts} greedy tests")
    ax.set_title(f"initial resolution, {len(config.seeds)} seeds, 95% bands")
    ax.legend(fontsize="small")
    save_figure(fig, config.out / "initial_resolution.png")

    results = {
        "episodes": list(config.episodes),
        "segments": list(config.segments),
        "seeds": list(config.seeds),
        "oracle_mean_steps": oracle_mean,
        "curves": curves,
        "runs": runs,
        "wall_seconds": time.perf_counter() - started,
    }
    write_json(config.out / "results.json", results)
    print(f"results: { {k: [round(v, 1) for v in c['mean_steps']] for k, c in curves.items()} }")
    return results


if __name__ == "__main__":
    main()
