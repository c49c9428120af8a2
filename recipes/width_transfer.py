"""Width transfer (section 2.2, eqs. 5-6): a policy learnt on one width serves others, over seeds.

Every seed learns on the 6-cm target (the Figure 6 run; all seeds as one batch),
then runs greedy tests with targets of other widths from one fixed start set
(valid for the widest target, hence for all), five ways: the raw d' of the new
object fed to the learnt map; d' mapped to the physically equivalent d' of the
6-cm target with the width given (WidthEquivalence, eq. 5); with the width
estimated online from the real and pseudo disparities (eq. 6); and both of these
with x_left shifted too, by half the imaged width difference
(``WidthEquivalence(shift_x_left=True)``: the target widens about its centre, where
the paper keeps x_left). Writes
config.json, results.json (``runs``: every seed's table; ``summary``: mean and
95% interval over seeds per width and mode; ``wall_seconds``), the TorchRL CSV
logs, width_transfer.png and status.json to ``--out`` (resumable: see
``recipes/state_map.py``).

    python recipes/width_transfer.py --out runs/width_transfer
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

from torchrl_stereonav.cli import CheckpointOptions, config_to_dict, run_main, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import ExperimentConfig, check_int  # noqa: E402
from torchrl_stereonav.experiment import build_trainer, test_runs, train_episodes  # noqa: E402
from torchrl_stereonav.oracle import plan  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.stats import figure_ci, summary_line  # noqa: E402
from torchrl_stereonav.training import evaluation_starts  # noqa: E402
from torchrl_stereonav.transforms import WidthEquivalence  # noqa: E402


@dataclass
class Config(ExperimentConfig, CheckpointOptions):
    """Width-transfer settings (the learnt width is env.target_width; each field is an option)."""

    seeds: tuple[int, ...] = field(default=tuple(range(8)), metadata={"help": "run seeds, e.g. 0-7"})
    out: Path = field(default=Path("runs/width_transfer"), metadata={"help": "output directory"})
    widths: tuple[float, ...] = field(default=(0.03, 0.045, 0.06, 0.07), metadata={"help": "test widths, m"})
    episodes: int = field(default=400, metadata={"help": "learning episodes per seed"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("episodes", self.episodes, 1)
        if not self.widths:
            raise ValueError("widths must name at least one test width")
        for width in self.widths:  # each must make a valid task (StereoNavConfig says why not)
            try:
                self.env.replace(target_width=width)
            except ValueError as error:
                raise ValueError(f"widths: {width!r} is not a test width this task takes: {error}") from None


MODES = ("raw", "given_width", "estimated_width", "given_width_shifted", "estimated_width_shifted")
FIGURES = ("mean_steps", "success_rate", "steps_ratio_to_oracle", "spl")


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="width_transfer")
    print(f"config: {config_to_dict(config)}" + (f" (resumed in {run_dir.path})" if run_dir.resumed else ""))
    started = time.perf_counter()

    trainer = build_trainer(config, logger=logger)
    train_episodes(trainer, config.episodes, run_dir, every=config.checkpoint_every,
                   seconds=config.checkpoint_seconds, progress=config.progress)  # fmt: skip
    train_width = config.env.target_width
    widest = config.env.replace(target_width=max(config.widths))
    starts = evaluation_starts(widest, config.eval.starts, config.eval.seed)

    per_seed = [{} for _ in config.seeds]
    summary = {}

    def results(summary: dict, complete: bool) -> dict:
        return {
            "train_width": train_width,
            "widths": list(config.widths),
            "complete": complete,  # False: the widths done so far (a later one failed or is running)
            "runs": [{"seed": seed, "num_cells": trainer.quantizer.map.run_cells(run), "table": row}
                     for run, (seed, row) in enumerate(zip(config.seeds, per_seed))],  # fmt: skip
            "summary": summary,
            "train_episodes": config.episodes,
            "wall_seconds": time.perf_counter() - started,
        }
    for width in config.widths:
        test_config = config.env.replace(target_width=width)
        transforms = {
            "raw": None,
            "given_width": WidthEquivalence(train_width, width=width, baseline=test_config.baseline),
            "estimated_width": WidthEquivalence(train_width, baseline=test_config.baseline),
            "given_width_shifted": WidthEquivalence(train_width, width=width, baseline=test_config.baseline,
                                                    shift_x_left=True),  # fmt: skip
            "estimated_width_shifted": WidthEquivalence(train_width, baseline=test_config.baseline, shift_x_left=True),
        }
        oracle = plan(test_config, starts["start_pose"], starts["target_position"]).steps
        summary[f"{width:g}"] = {}
        for mode in MODES:
            tests = test_runs(trainer, dataclasses.replace(config, env=test_config), starts, oracle,
                              observation_transform=transforms[mode])  # fmt: skip
            for row, test in zip(per_seed, tests):
                row.setdefault(f"{width:g}", {})[mode] = {k: test[k] for k in FIGURES}
            summary[f"{width:g}"][mode] = {k: figure_ci(k, (t[k] for t in tests)) for k in FIGURES}
            if mode.startswith("estimated"):  # estimates at or past the baseline, taken as b - min_gap
                estimate = transforms[mode]
                summary[f"{width:g}"][mode]["clipped_estimates"] = {"steps": estimate.clipped_steps,
                                                                    "of": estimate.estimated_steps}  # fmt: skip
            logger.log_scalar(f"eval/{mode}_mean_steps_w{width}", summary[f"{width:g}"][mode]["mean_steps"]["mean"],
                              step=0)  # fmt: skip
        summary[f"{width:g}"]["oracle_mean_steps"] = float(oracle.double().mean())
        write_json(config.out / "results.json", results(summary, complete=False))  # each width as it is done

    if config.figures:
        fig, ax = plt.subplots(figsize=(7, 4))
        offsets = {mode: (k - (len(MODES) - 1) / 2) * 0.16 for k, mode in enumerate(MODES)}
        for mode in MODES:
            stats = [summary[f"{w:g}"][mode]["mean_steps"] for w in config.widths]
            errors = [[s["mean"] - (s["ci95_low"] or s["mean"]) for s in stats],
                      [(s["ci95_high"] or s["mean"]) - s["mean"] for s in stats]]  # fmt: skip
            ax.bar([i + offsets[mode] for i in range(len(config.widths))], [s["mean"] for s in stats], width=0.16,
                   yerr=errors, capsize=2, label=mode)  # fmt: skip
        ax.plot(range(len(config.widths)), [summary[f"{w:g}"]["oracle_mean_steps"] for w in config.widths],
                "k:", marker="x", label="oracle")  # fmt: skip
        ax.set_xticks(range(len(config.widths)), [f"{w * 100:g} cm" for w in config.widths])
        ax.set_ylabel(f"mean steps of {config.eval.starts} greedy tests")
        ax.set_title(f"learnt on {train_width * 100:g} cm, tested on other widths ({len(config.seeds)} seeds, 95%)")
        ax.legend(fontsize="small")
        save_figure(fig, config.out / "width_transfer.png")

    out = results(summary, complete=True)
    write_json(config.out / "results.json", out)
    run_dir.complete()
    steps = {f"{float(w) * 100:g} cm {mode}": (r[mode]["mean_steps"], ".1f") for w, r in summary.items() for mode in MODES}
    print(summary_line(steps, seeds=len(config.seeds), seconds=out["wall_seconds"]) + " (mean steps)")
    return out


if __name__ == "__main__":
    run_main(main)
