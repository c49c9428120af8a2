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
from torchrl.envs import CatTensors, Compose, GrayScale, InitTracker, RewardScaling, ToTensorImage, TransformedEnv  # noqa: E402
from torchrl.modules import MLP, ConvNet  # noqa: E402

from torchrl_stereonav import StereoNavConfig, StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import config_to_dict, exit_on_interrupt, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import check_int  # noqa: E402
from torchrl_stereonav.dqn import DQNRecipeConfig, dqn_results, learning_curve_figure, train_dqn  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.training import evaluate, evaluation_starts  # noqa: E402
from torchrl_stereonav.transforms import DownsampleImage  # noqa: E402

IMAGES = ["pixels_left", "pixels_right"]


@dataclass
class Config(DQNRecipeConfig):
    """DQN-on-pixels settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/dqn_pixels"), metadata={"help": "output directory"})
    batch_size: int = field(default=64, metadata={"help": "replay sample size"})
    buffer_size: int = field(default=20_000, metadata={"help": "replay capacity (38 KB a frame)"})
    lr: float = field(default=5e-4, metadata={"help": "Adam learning rate"})
    downsample: int = field(default=4, metadata={"help": "block size of the image average"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("downsample", self.downsample, 1)
        height, width = StereoNavConfig().image_height, StereoNavConfig().image_width
        if height % self.downsample or width % self.downsample:
            raise ValueError(f"downsample must divide the {height} x {width} images, got {self.downsample}")


def image_pipeline(factor: int) -> Compose:
    return Compose(
        ToTensorImage(in_keys=IMAGES),
        GrayScale(in_keys=IMAGES),
        DownsampleImage(factor, in_keys=IMAGES),
        CatTensors(in_keys=IMAGES, out_key="pixels", dim=-3),
    )


def main(argv: list[str] | None = None) -> dict:
    # No resume checkpoints (TorchRL's collector cannot be restored mid-run): --resume
    # of an interrupted run starts it over, which gives the same result.
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="dqn_pixels",
                                        resumable=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    torch.manual_seed(config.seed)
    device = torch.device(config.device)
    base = StereoNavEnv(batch_size=[config.envs], seed=config.seed, device=device, from_pixels=True,
                        max_episode_steps=config.max_episode_steps)  # fmt: skip
    # InitTracker: what TorchRL's collectors expect beside a module policy (is_init).
    env = TransformedEnv(base, Compose(InitTracker(), image_pipeline(config.downsample), RewardScaling(0.0, 1e-3)))
    value_net = nn.Sequential(
        ConvNet(num_cells=[16, 32, 32], kernel_sizes=[5, 3, 3], strides=[2, 2, 2], device=device),
        MLP(out_features=base.config.num_actions, num_cells=[128], device=device),
    )
    value_net(env.reset()["pixels"])  # materialise the lazy layers before the target copy
    settings = config.settings()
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
    run_dir.complete()
    print(f"results: {results}")
    return results


if __name__ == "__main__":
    with exit_on_interrupt():
        main()
