"""TorchRL's own DQN on StereoNavEnv's features (x_left, d'): the neural swap-in.

The TorchRL sota-implementations pattern, unmodified (``torchrl_stereonav.dqn``):
a ``Collector`` with an epsilon-greedy ``QValueActor`` (an MLP on normalised
x_left and d'), a replay buffer, ``DQNLoss`` with a delayed target network and
``SoftUpdate``. Rewards are scaled by 1/1000 (``RewardScaling``) for the network.
Tested like the paper recipes: greedy tests from the same fixed, seeded start set,
against the oracle, at a budget of environment steps comparable to the Figure 6
run. Writes config.json, results.json, the TorchRL CSV logs and
learning_curve.png to ``--out``.

    python recipes/dqn_features.py --out runs/dqn_features
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.envs import RewardScaling, TransformedEnv  # noqa: E402
from torchrl.modules import MLP  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, start_run, write_json  # noqa: E402
from torchrl_stereonav.dqn import DQNSettings, dqn_results, learning_curve_figure, train_dqn  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.training import evaluate, evaluation_starts  # noqa: E402


@dataclass
class Config:
    """DQN settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/dqn_features"), metadata={"help": "output directory"})
    frames: int = field(default=17_408, metadata={"help": "environment steps (Figure 6 used 17,400)"})
    envs: int = field(default=8, metadata={"help": "robots stepped together by the collector"})
    batch_size: int = field(default=128, metadata={"help": "replay sample size"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    gamma: float = field(default=0.9, metadata={"help": "discount (the paper's 0.9)"})
    hidden: int = field(default=64, metadata={"help": "MLP width (two hidden layers)"})
    seed: int = field(default=0, metadata={"help": "seed of env, network and exploration"})
    max_episode_steps: int = field(default=200, metadata={"help": "episode / test step cap"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests"})
    eval_seed: int = field(default=2024, metadata={"help": "seed of the fixed test starts"})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    progress: bool = field(default=True, metadata={"help": "tqdm progress bar"})


class Features(nn.Module):
    """``(x_left, d')`` int64 -> float features: x_left to [-1, 1], d' / 32."""

    def __init__(self, image_width: int) -> None:
        super().__init__()
        self.image_width = image_width

    def forward(self, physical_state: torch.Tensor) -> torch.Tensor:
        x = physical_state[..., 0].float() / (self.image_width - 1) * 2 - 1
        d = physical_state[..., 1].float() / 32
        return torch.stack((x, d), dim=-1)


def main(argv: list[str] | None = None) -> dict:
    config, logger = start_run(
        Config, argv, description=__doc__.splitlines()[0], exp_name="dqn_features"
    )
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    torch.manual_seed(config.seed)  # the network's initial weights and EGreedy's draws
    device = torch.device(config.device)
    base = StereoNavEnv(batch_size=[config.envs], seed=config.seed, device=device,
                        max_episode_steps=config.max_episode_steps)  # fmt: skip
    env = TransformedEnv(base, RewardScaling(loc=0.0, scale=1e-3))
    value_net = nn.Sequential(
        Features(base.config.image_width),
        MLP(in_features=2, out_features=base.config.num_actions, num_cells=[config.hidden] * 2),
    ).to(device)
    settings = DQNSettings(frames=config.frames, batch_size=config.batch_size, lr=config.lr, gamma=config.gamma)
    q_module, curve = train_dqn(env, value_net, ["physical_state"], settings, logger=logger,
                                progress=config.progress)  # fmt: skip
    train_seconds = time.perf_counter() - started

    starts = evaluation_starts(base.config, config.eval_starts, config.eval_seed)
    with torch.no_grad():
        result = evaluate(base.config, None, q_module.cpu(), starts)
    save_figure(learning_curve_figure(curve, "DQN on (x_left, d') features"), config.out / "learning_curve.png")
    results = dqn_results(
        "torchrl DQNLoss + QValueActor, MLP on (x_left, d')",
        curve,
        result,
        train_seconds=train_seconds,
        wall_seconds=time.perf_counter() - started,
        seed=config.seed,
        device=str(device),
    )
    for key in ("eval_mean_steps", "eval_success_rate", "steps_ratio_to_oracle"):
        logger.log_scalar(f"eval/{key[5:] if key.startswith('eval_') else key}", results[key],
                          step=results["train_frames"])  # fmt: skip
    write_json(config.out / "results.json", results)
    print(f"results: {results}")
    return results


if __name__ == "__main__":
    main()
