"""Figure 6: the state map after 400 learning episodes from random starts.

The paper's main experiment: a 10 x 7 static map (x_left uniform, d' logarithmic),
Watkins Q(lambda) with alpha 0.6, gamma 0.9, lambda 0.8, greedy with
probability 0.8, cells split on ambiguous states and action loops. After
learning, 100 greedy tests from a fixed, seeded start set are compared with the
oracle's fewest steps. Writes config.json, results.json, the TorchRL CSV logs,
state_map.png, learning_curve.png and checkpoint.pt to ``--out``.

    python recipes/state_map.py --out runs/state_map
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer  # noqa: E402

from torchrl_stereonav import ACTION_NAMES, StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, start_run, write_json  # noqa: E402
from torchrl_stereonav.plotting import plot_state_map, save_figure  # noqa: E402
from torchrl_stereonav.training import (  # noqa: E402
    AgentConfig,
    OnlineTrainer,
    evaluate,
    evaluation_starts,
    save_checkpoint,
)


@dataclass
class Config:
    """Figure 6 settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/state_map"), metadata={"help": "output directory"})
    episodes: int = field(default=400, metadata={"help": "learning episodes (paper: 400)"})
    seed: int = field(default=0, metadata={"help": "seed of starts and exploration"})
    n_x: int = field(default=10, metadata={"help": "uniform x_left segments (paper: 10)"})
    n_d: int = field(default=7, metadata={"help": "logarithmic d' regions (paper: 7)"})
    alpha: float = field(default=0.6, metadata={"help": "step size (paper: 0.6)"})
    gamma: float = field(default=0.9, metadata={"help": "discount (paper: 0.9)"})
    lam: float = field(default=0.8, metadata={"help": "trace decay (paper: 0.8)"})
    greedy_prob: float = field(default=0.8, metadata={"help": "the paper's epsilon (0.8)"})
    alpha_visits: int | None = field(default=None, metadata={
        "help": "not the paper: step size alpha*k/(k+n) after n updates of a (cell, action); default constant"})
    max_episode_steps: int = field(default=200, metadata={"help": "episode step cap"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests (paper: 100)"})
    eval_seed: int = field(default=2024, metadata={"help": "seed of the fixed test starts"})
    buffer_size: int = field(default=100_000, metadata={"help": "replay buffer capacity"})
    progress: bool = field(default=True, metadata={"help": "tqdm progress bar"})


def learning_curve(records: list[dict], path: Path) -> None:
    steps = torch.tensor([r["steps"] for r in records], dtype=torch.float64)
    window = min(20, len(steps))
    smooth = torch.nn.functional.avg_pool1d(steps.view(1, 1, -1), window, 1).flatten()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(range(1, len(steps) + 1), steps.tolist(), color="0.75", linewidth=0.8, label="episode")
    ax.plot(range(window, len(steps) + 1), smooth.tolist(), color="tab:blue", label=f"mean of {window}")
    ax.set_xlabel("learning episode")
    ax.set_ylabel("steps to catch (cap = truncated)")
    ax.set_yscale("log")
    ax.legend()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    config, logger = start_run(
        Config, argv, description=__doc__.splitlines()[0], exp_name="state_map"
    )
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()

    env = StereoNavEnv(seed=config.seed, max_episode_steps=config.max_episode_steps)
    agent = AgentConfig(n_x=config.n_x, n_d=config.n_d, alpha=config.alpha, gamma=config.gamma,
                        lam=config.lam, greedy_prob=config.greedy_prob, alpha_visits=config.alpha_visits)  # fmt: skip
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(config.buffer_size))
    trainer = OnlineTrainer(env, agent, logger=logger, replay_buffer=buffer)
    records = trainer.run(episodes=config.episodes, progress=config.progress)
    train_seconds = time.perf_counter() - started

    starts = evaluation_starts(env.config, config.eval_starts, config.eval_seed)
    result = evaluate(env.config, trainer.quantizer, trainer.q, starts)
    for key in ("mean_steps", "success_rate", "steps_ratio_to_oracle"):
        logger.log_scalar(f"eval/{key}", result[key], step=trainer.frames)

    # Cells never updated (all values 0) are left unfilled rather than shown as action 0.
    table = trainer.q.table
    greedy = torch.where((table == 0).all(dim=1), -1, table.argmax(dim=1))
    ax = plot_state_map(trainer.quantizer, greedy_action=greedy, action_names=ACTION_NAMES)
    save_figure(ax.figure, config.out / "state_map.png")
    learning_curve(records, config.out / "learning_curve.png")
    save_checkpoint(trainer, config.out / "checkpoint.pt")

    q = trainer.quantizer
    results = {
        "initial_cells": q.initial_cells,
        "final_cells": q.num_cells,
        "new_cells": q.num_cells - q.initial_cells,
        "split_events": trainer.trigger.splits,
        "ambiguous_triggers": trainer.trigger.ambiguous_triggers,
        "loop_triggers": trainer.trigger.loop_triggers,
        "train_episodes": len(records),
        "train_frames": trainer.frames,
        "train_success_rate_last_50": sum(r["caught"] for r in records[-50:]) / max(1, len(records[-50:])),
        "eval_mean_steps": result["mean_steps"],
        "eval_success_rate": result["success_rate"],
        "eval_mean_steps_success": result["mean_steps_success"],
        "oracle_mean_steps": result["oracle_mean_steps"],
        "steps_ratio_to_oracle": result["steps_ratio_to_oracle"],
        "eval_starts": config.eval_starts,
        "train_seconds": train_seconds,
        "wall_seconds": time.perf_counter() - started,
        "seed": config.seed,
        "paper": {"initial_cells": 70, "new_cells": "about 15", "episodes": 400},
    }
    write_json(config.out / "results.json", results)
    print(f"results: {results}")
    return results


if __name__ == "__main__":
    main()
