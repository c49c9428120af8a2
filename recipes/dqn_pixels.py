"""TorchRL's own DQN on StereoNavEnv's stereo pixels: a small CNN over both images.

The images go through TorchRL transforms (``ToTensorImage``, ``GrayScale``), a
4x block average (``DownsampleImage``: TorchRL's ``Resize`` needs torchvision,
which this torch build cannot install beside it) and ``CatTensors`` into one
``[2, 60, 80]`` observation, left and right image as two channels, so the network
can see the disparity. Everything else is the DQN of ``recipes/dqn_features.py``
(``torchrl_stereonav.dqn``). Writes config.json, results.json, the TorchRL CSV
logs and learning_curve.png to ``--out``.

    python recipes/dqn_pixels.py --out runs/dqn_pixels
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.envs import CatTensors, Compose, GrayScale, RewardScaling, ToTensorImage, TransformedEnv  # noqa: E402
from torchrl.modules import MLP, ConvNet  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, start_run, write_json  # noqa: E402
from torchrl_stereonav.dqn import DQNSettings, dqn_results, learning_curve_figure, train_dqn  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.training import evaluate, evaluation_starts  # noqa: E402
from torchrl_stereonav.transforms import DownsampleImage  # noqa: E402

IMAGES = ["pixels_left", "pixels_right"]


@dataclass
class Config:
    """DQN-on-pixels settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/dqn_pixels"), metadata={"help": "output directory"})
    frames: int = field(default=17_408, metadata={"help": "environment steps (Figure 6 used 17,400)"})
    envs: int = field(default=8, metadata={"help": "robots stepped together by the collector"})
    batch_size: int = field(default=64, metadata={"help": "replay sample size"})
    buffer_size: int = field(default=20_000, metadata={"help": "replay capacity (38 KB a frame)"})
    lr: float = field(default=5e-4, metadata={"help": "Adam learning rate"})
    gamma: float = field(default=0.9, metadata={"help": "discount (the paper's 0.9)"})
    downsample: int = field(default=4, metadata={"help": "block size of the image average"})
    seed: int = field(default=0, metadata={"help": "seed of env, network and exploration"})
    max_episode_steps: int = field(default=200, metadata={"help": "episode / test step cap"})
    eval_starts: int = field(default=100, metadata={"help": "greedy tests"})
    eval_seed: int = field(default=2024, metadata={"help": "seed of the fixed test starts"})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    progress: bool = field(default=True, metadata={"help": "tqdm progress bar"})


def image_pipeline(factor: int) -> Compose:
    return Compose(
        ToTensorImage(in_keys=IMAGES),
        GrayScale(in_keys=IMAGES),
        DownsampleImage(factor, in_keys=IMAGES),
        CatTensors(in_keys=IMAGES, out_key="pixels", dim=-3),
    )


def main(argv: list[str] | None = None) -> dict:
    config, logger = start_run(
        Config, argv, description=__doc__.splitlines()[0], exp_name="dqn_pixels"
    )
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    torch.manual_seed(config.seed)
    device = torch.device(config.device)
    base = StereoNavEnv(batch_size=[config.envs], seed=config.seed, device=device, from_pixels=True,
                        max_episode_steps=config.max_episode_steps)  # fmt: skip
    env = TransformedEnv(base, Compose(image_pipeline(config.downsample), RewardScaling(0.0, 1e-3)))
    value_net = nn.Sequential(
        ConvNet(num_cells=[16, 32, 32], kernel_sizes=[5, 3, 3], strides=[2, 2, 2], device=device),
        MLP(out_features=base.config.num_actions, num_cells=[128], device=device),
    )
    value_net(env.reset()["pixels"])  # materialise the lazy layers before the target copy
    settings = DQNSettings(frames=config.frames, batch_size=config.batch_size, lr=config.lr,
                           gamma=config.gamma, buffer_size=config.buffer_size)  # fmt: skip
    q_module, curve = train_dqn(env, value_net, ["pixels"], settings, logger=logger, progress=config.progress)
    train_seconds = time.perf_counter() - started

    pixel_config = base.config
    starts = evaluation_starts(pixel_config.replace(from_pixels=False), config.eval_starts, config.eval_seed)
    pipeline = image_pipeline(config.downsample)
    with torch.no_grad():
        result = evaluate(pixel_config, None, q_module.cpu(), starts,
                          observation_transform=lambda td: pipeline(td))  # fmt: skip
    save_figure(learning_curve_figure(curve, "DQN on stereo pixels"), config.out / "learning_curve.png")
    results = dqn_results(
        "torchrl DQNLoss + QValueActor, CNN on both images (2 x 60 x 80)",
        curve,
        result,
        train_seconds=train_seconds,
        wall_seconds=time.perf_counter() - started,
        seed=config.seed,
        device=str(device),
    )
    write_json(config.out / "results.json", results)
    print(f"results: {results}")
    return results


if __name__ == "__main__":
    main()
