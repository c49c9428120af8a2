"""TorchRL's own DQN on StereoNavEnv's features (x_left, d'): the neural swap-in.

The TorchRL sota-implementations pattern, unmodified: a ``Collector`` with an
epsilon-greedy ``QValueActor`` (an MLP on normalised x_left and d'), a replay
buffer, ``DQNLoss`` with a delayed target network and ``SoftUpdate``. Rewards
are scaled by 1/1000 (``RewardScaling``) for the network. Tested like the paper
recipes: greedy tests from the same fixed, seeded start set, against the oracle,
at a budget of environment steps comparable to the Figure 6 run. Writes
config.json, results.json, the TorchRL CSV logs and learning_curve.png to ``--out``.

    python recipes/dqn_features.py --out runs/dqn_features
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from tensordict.nn import TensorDictModule, TensorDictSequential  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer  # noqa: E402
from torchrl.envs import RewardScaling, TransformedEnv  # noqa: E402
from torchrl.modules import MLP, EGreedyModule, QValueActor  # noqa: E402
from torchrl.objectives import DQNLoss, SoftUpdate  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, start_run, write_json  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.training import evaluate, evaluation_starts  # noqa: E402


@dataclass
class Config:
    """DQN settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/dqn_features"), metadata={"help": "output directory"})
    frames: int = field(default=20_000, metadata={"help": "environment steps (Figure 6 uses ~17k)"})
    envs: int = field(default=8, metadata={"help": "robots stepped together by the collector"})
    frames_per_batch: int = field(default=64, metadata={"help": "collector batch"})
    updates_per_batch: int = field(default=4, metadata={"help": "gradient steps per batch"})
    batch_size: int = field(default=128, metadata={"help": "replay sample size"})
    buffer_size: int = field(default=50_000, metadata={"help": "replay capacity"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    gamma: float = field(default=0.9, metadata={"help": "discount (the paper's 0.9)"})
    target_eps: float = field(default=0.99, metadata={"help": "SoftUpdate decay of the target net"})
    eps_init: float = field(default=1.0, metadata={"help": "initial exploration"})
    eps_end: float = field(default=0.05, metadata={"help": "final exploration"})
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
    spec = env.action_spec_unbatched  # one robot's action spec
    actor = QValueActor(value_net, in_keys=["physical_state"], spec=spec)
    greedy = EGreedyModule(spec, eps_init=config.eps_init, eps_end=config.eps_end,
                           annealing_num_steps=config.frames // 2)  # fmt: skip
    policy = TensorDictSequential(actor, greedy)
    collector = Collector(env, policy, frames_per_batch=config.frames_per_batch,
                          total_frames=config.frames, device=device)  # fmt: skip
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(config.buffer_size, device=device),
                                    batch_size=config.batch_size)  # fmt: skip
    loss = DQNLoss(actor, action_space=spec, delay_value=True)
    loss.make_value_estimator(gamma=config.gamma)
    target = SoftUpdate(loss, eps=config.target_eps)
    optimiser = torch.optim.Adam(loss.parameters(), lr=config.lr)

    frames, curve = 0, []
    bar = tqdm(total=config.frames, disable=not config.progress, desc="frames")
    for data in collector:
        buffer.extend(data.reshape(-1))
        frames += data.numel()
        bar.update(data.numel())
        greedy.step(data.numel())
        if len(buffer) >= config.batch_size:
            for _ in range(config.updates_per_batch):
                values = loss(buffer.sample())
                optimiser.zero_grad()
                values["loss"].backward()
                optimiser.step()
                target.step()
            logger.log_scalar("train/loss", values["loss"].item(), step=frames)
        caught = float(data["next", "terminated"].float().sum())
        curve.append((frames, caught))
        logger.log_scalar("train/catches_per_batch", caught, step=frames)
    bar.close()
    collector.shutdown()
    train_seconds = time.perf_counter() - started

    starts = evaluation_starts(base.config, config.eval_starts, config.eval_seed)
    q_module = TensorDictModule(value_net, in_keys=["physical_state"], out_keys=["action_value"])
    with torch.no_grad():
        result = evaluate(base.config, None, q_module.cpu(), starts)
    for key in ("mean_steps", "success_rate", "steps_ratio_to_oracle"):
        logger.log_scalar(f"eval/{key}", result[key], step=frames)

    fig, ax = plt.subplots(figsize=(7, 4))
    xs = [f for f, _ in curve]
    ys = torch.tensor([c for _, c in curve]).cumsum(0).tolist()
    ax.plot(xs, ys)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("catches so far (training)")
    ax.set_title("DQN on (x_left, d') features")
    save_figure(fig, config.out / "learning_curve.png")

    results = {
        "method": "torchrl DQNLoss + QValueActor, MLP on (x_left, d')",
        "train_frames": frames,
        "train_catches": int(sum(c for _, c in curve)),
        "eval_mean_steps": result["mean_steps"],
        "eval_success_rate": result["success_rate"],
        "eval_mean_steps_success": result["mean_steps_success"],
        "oracle_mean_steps": result["oracle_mean_steps"],
        "steps_ratio_to_oracle": result["steps_ratio_to_oracle"],
        "train_seconds": train_seconds,
        "wall_seconds": time.perf_counter() - started,
        "seed": config.seed,
        "device": str(device),
    }
    write_json(config.out / "results.json", results)
    print(f"results: {results}")
    return results


if __name__ == "__main__":
    main()
