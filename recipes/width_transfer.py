"""Width transfer (section 2.2, eqs. 5-6): a policy learnt on one width serves others.

Learns on the 6-cm target (the Figure 6 run), then runs greedy tests with targets
of other widths from one fixed start set (valid for the widest target, hence for
all), three ways: the raw d' of the new object fed to the learnt map; d' mapped
to the physically equivalent d' of the 6-cm target with the width given
(WidthEquivalence, eq. 5); and with the width estimated online from the real and
pseudo disparities (eq. 6). Writes config.json, results.json (the table), the
TorchRL CSV logs and width_transfer.png to ``--out``.

    python recipes/width_transfer.py --out runs/width_transfer
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, start_run, write_json  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.oracle import plan  # noqa: E402
from torchrl_stereonav.training import AgentConfig, OnlineTrainer, evaluate, evaluation_starts  # noqa: E402
from torchrl_stereonav.transforms import WidthEquivalence  # noqa: E402


@dataclass
class Config:
    """Width-transfer settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/width_transfer"), metadata={"help": "output directory"})
    train_width: float = field(default=0.06, metadata={"help": "width learnt on (paper: 0.06 m)"})
    widths: tuple[float, ...] = field(default=(0.03, 0.045, 0.06, 0.07), metadata={"help": "test widths, m"})
    episodes: int = field(default=400, metadata={"help": "learning episodes"})
    seed: int = field(default=0, metadata={"help": "learning seed"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests per width"})
    eval_seed: int = field(default=2024, metadata={"help": "seed of the fixed test starts"})
    max_episode_steps: int = field(default=200, metadata={"help": "episode / test step cap"})
    progress: bool = field(default=True, metadata={"help": "tqdm progress bar"})


MODES = ("raw", "given_width", "estimated_width")


def main(argv: list[str] | None = None) -> dict:
    config, logger = start_run(
        Config, argv, description=__doc__.splitlines()[0], exp_name="width_transfer"
    )
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()

    env = StereoNavEnv(seed=config.seed, max_episode_steps=config.max_episode_steps,
                       target_width=config.train_width)  # fmt: skip
    trainer = OnlineTrainer(env, AgentConfig(), logger=logger)
    trainer.run(episodes=config.episodes, progress=config.progress)
    widest = env.config.replace(target_width=max(config.widths))
    starts = evaluation_starts(widest, config.eval_starts, config.eval_seed)

    table = {}
    for width in config.widths:
        test_config = env.config.replace(target_width=width)
        transforms = {
            "raw": None,
            "given_width": WidthEquivalence(config.train_width, width=width, baseline=test_config.baseline),
            "estimated_width": WidthEquivalence(config.train_width, baseline=test_config.baseline),
        }
        oracle = plan(test_config, starts["pose"], starts["target_position"]).steps
        row = {}
        for mode in MODES:
            result = evaluate(test_config, trainer.quantizer, trainer.q, starts,
                              observation_transform=transforms[mode], oracle_steps=oracle)  # fmt: skip
            result.pop("steps")
            row[mode] = result
            logger.log_scalar(f"eval/{mode}_mean_steps_w{width}", result["mean_steps"], step=0)
        table[f"{width:g}"] = row

    fig, ax = plt.subplots(figsize=(7, 4))
    offsets = {"raw": -0.25, "given_width": 0.0, "estimated_width": 0.25}
    for mode in MODES:
        ax.bar([i + offsets[mode] for i in range(len(config.widths))],
               [table[f"{w:g}"][mode]["mean_steps"] for w in config.widths], width=0.25, label=mode)  # fmt: skip
    ax.plot(range(len(config.widths)), [table[f"{w:g}"]["raw"]["oracle_mean_steps"] for w in config.widths],
            "k:", marker="x", label="oracle")  # fmt: skip
    ax.set_xticks(range(len(config.widths)), [f"{w * 100:g} cm" for w in config.widths])
    ax.set_ylabel(f"mean steps of {config.eval_starts} greedy tests")
    ax.set_title(f"policy learnt on {config.train_width * 100:g} cm, tested on other widths")
    ax.legend(fontsize="small")
    save_figure(fig, config.out / "width_transfer.png")

    results = {
        "train_width": config.train_width,
        "widths": list(config.widths),
        "table": table,
        "train_episodes": config.episodes,
        "num_cells": trainer.quantizer.num_cells,
        "seed": config.seed,
        "wall_seconds": time.perf_counter() - started,
    }
    write_json(config.out / "results.json", results)
    summary = {w: {m: round(r[m]["mean_steps"], 1) for m in MODES} for w, r in table.items()}
    print(f"results: {summary}")
    return results


if __name__ == "__main__":
    main()
