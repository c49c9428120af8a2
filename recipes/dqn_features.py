"""TorchRL's own DQN on StereoNavEnv's features (x_left, d'): the neural swap-in.

The TorchRL sota-implementations pattern, unmodified (``torchrl_stereonav.dqn``):
a ``Collector`` with an epsilon-greedy ``QValueActor`` (an MLP on normalised
x_left and d'), a replay buffer, ``DQNLoss`` with a delayed target network and
``SoftUpdate``. Rewards are scaled by 1/1000 (``RewardScaling``) for the network.
Tested like the paper recipes: greedy tests from the same fixed, seeded start set,
against the oracle, at a budget of environment steps comparable to the Figure 6
run, for each of ``--seeds`` (8 by default) one after another, then the mean, 95%
interval and IQM over seeds. Writes config.json, results.json, seeds/seed{s}.json,
the TorchRL CSV logs and learning_curve.png to ``--out``.

    python recipes/dqn_features.py --out runs/dqn_features --seeds 0-7
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.envs import Compose, InitTracker, RewardScaling, TransformedEnv  # noqa: E402
from torchrl.modules import MLP  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import RunOptions, config_to_dict, run_main, start_run  # noqa: E402
from torchrl_stereonav.config import check_int  # noqa: E402
from torchrl_stereonav.dqn import DQNRecipeConfig, DQNSettings, StateFeatures, run_seeds, test_network, train_dqn  # noqa: E402


@dataclass
class Config(DQNRecipeConfig, RunOptions):
    """DQN settings (each field is a command-line option; env/dqn/eval ones dotted)."""

    out: Path = field(default=Path("runs/dqn_features"), metadata={"help": "output directory"})
    # 22,016 steps: the budget the tabular paper preset is compared at (about 22k), checked on
    # the validation starts (seed 7) over seeds 0-7 before the tests: 98% caught, worst seed 84%.
    dqn: DQNSettings = field(default_factory=lambda: DQNSettings(frames=22_016))
    hidden: int = field(default=64, metadata={"help": "MLP width (two hidden layers)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("hidden", self.hidden, 1)


def train_and_test(config: Config, seed: int, logger) -> tuple[dict, list, float]:
    """One seed: DQN for ``config.dqn.frames`` steps, then the greedy tests."""
    started = time.perf_counter()
    torch.manual_seed(seed)  # the network's initial weights and EGreedy's draws
    device = torch.device(config.device)
    base = StereoNavEnv(config.env, batch_size=[config.envs], seed=seed, device=device)
    # InitTracker: what TorchRL's collectors expect beside a module policy (is_init).
    env = TransformedEnv(base, Compose(InitTracker(), RewardScaling(loc=0.0, scale=1e-3)))
    value_net = nn.Sequential(
        StateFeatures(base.config.image_width),
        MLP(in_features=2, out_features=base.config.num_actions, num_cells=[config.hidden] * 2),
    ).to(device)
    q_module, curve = train_dqn(env, value_net, ["physical_state"], config.dqn, logger=logger,
                                progress=config.progress, prefix=f"seed{seed}/")  # fmt: skip
    train_seconds = time.perf_counter() - started
    return test_network(base.config, q_module, config.eval), curve, train_seconds


METHOD = "torchrl DQNLoss + QValueActor, MLP on (x_left, d')"


def main(argv: list[str] | None = None) -> dict:
    # Each seed's results are kept as it finishes; --resume trains the unfinished seeds
    # (TorchRL's collector cannot be restored mid-run, so an unfinished seed starts over).
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="dqn_features",
                                        keep_on_resume=True, replays_logs=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    results = run_seeds(config, run_dir, lambda seed: train_and_test(config, seed, logger), method=METHOD,
                        title="DQN on (x_left, d') features", logger=logger)  # fmt: skip
    print(f"summary: {results['summary']}")
    return results


if __name__ == "__main__":
    run_main(main)
