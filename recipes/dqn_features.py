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
from torchrl.envs import Compose, InitTracker, RewardScaling, TransformedEnv  # noqa: E402
from torchrl.modules import MLP  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, exit_on_interrupt, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import check_int  # noqa: E402
from torchrl_stereonav.dqn import DQNRecipeConfig, dqn_results, learning_curve_figure, train_dqn  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.training import evaluate, evaluation_starts  # noqa: E402


@dataclass
class Config(DQNRecipeConfig):
    """DQN settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/dqn_features"), metadata={"help": "output directory"})
    hidden: int = field(default=64, metadata={"help": "MLP width (two hidden layers)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("hidden", self.hidden, 1)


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
    # No resume checkpoints (TorchRL's collector cannot be restored mid-run): --resume
    # of an interrupted run starts it over, which gives the same result.
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="dqn_features",
                                        resumable=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    torch.manual_seed(config.seed)  # the network's initial weights and EGreedy's draws
    device = torch.device(config.device)
    base = StereoNavEnv(batch_size=[config.envs], seed=config.seed, device=device,
                        max_episode_steps=config.max_episode_steps)  # fmt: skip
    # InitTracker: what TorchRL's collectors expect beside a module policy (is_init).
    env = TransformedEnv(base, Compose(InitTracker(), RewardScaling(loc=0.0, scale=1e-3)))
    value_net = nn.Sequential(
        Features(base.config.image_width),
        MLP(in_features=2, out_features=base.config.num_actions, num_cells=[config.hidden] * 2),
    ).to(device)
    settings = config.settings()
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
    run_dir.complete()
    print(f"results: {results}")
    return results


if __name__ == "__main__":
    with exit_on_interrupt():
        main()
