"""TorchRL's own DQN on StereoNavEnv's stereo pixels: a small CNN over both images.

The images go through TorchRL transforms (``ToTensorImage``, ``GrayScale``), a
4x block average (``DownsampleImage``: TorchRL's ``Resize`` needs torchvision,
which this torch build cannot install beside it) and ``CatTensors`` into one
``[2, 60, 80]`` observation, left and right image as two channels, so the network
can see the disparity. Everything else is the DQN of ``recipes/dqn_features.py``
(``torchrl_stereonav.dqn``), for each of ``--seeds`` (8 by default). Writes
config.json, results.json, seeds/seed{s}.json, the TorchRL CSV logs and
learning_curve.png to ``--out``.

    python recipes/dqn_pixels.py --out runs/dqn_pixels --seeds 0-7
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
from torchrl.envs import CatTensors, Compose, GrayScale, InitTracker, RewardScaling, ToTensorImage, TransformedEnv  # noqa: E402
from torchrl.modules import MLP, ConvNet  # noqa: E402

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import RunOptions, config_to_dict, run_main, start_run  # noqa: E402
from torchrl_stereonav.config import check_int  # noqa: E402
from torchrl_stereonav.dqn import DQNRecipeConfig, run_seeds, test_network, train_dqn  # noqa: E402
from torchrl_stereonav.neural import DQNConfig  # noqa: E402
from torchrl_stereonav.stats import headline, summary_line  # noqa: E402
from torchrl_stereonav.transforms import DownsampleImage  # noqa: E402

IMAGES = ["pixels_left", "pixels_right"]


@dataclass
class Config(DQNRecipeConfig, RunOptions):
    """DQN-on-pixels settings (each field is a command-line option; env/dqn/eval ones dotted)."""

    out: Path = field(default=Path("runs/dqn_pixels"), metadata={"help": "output directory"})
    # TorchRL DQNLoss's L2 loss and epsilon annealed over half the frames, as the recorded results
    # ran; a smaller replay sample and capacity (38 KB a frame) and a smaller step size for the CNN.
    dqn: DQNConfig = field(default_factory=lambda: DQNConfig(frames=17_408, batch_size=64, buffer_size=20_000, lr=5e-4,
                                                             loss="l2", eps_fraction=0.5))  # fmt: skip
    downsample: int = field(default=4, metadata={"help": "block size of the image average"})

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("downsample", self.downsample, 1)
        height, width = self.env.image_height, self.env.image_width
        if height % self.downsample or width % self.downsample:
            raise ValueError(f"downsample must divide the {height} x {width} images, got {self.downsample}")


def image_pipeline(factor: int) -> Compose:
    return Compose(
        ToTensorImage(in_keys=IMAGES),
        GrayScale(in_keys=IMAGES),
        DownsampleImage(factor, in_keys=IMAGES),
        CatTensors(in_keys=IMAGES, out_key="pixels", dim=-3),
    )


def train_and_test(config: Config, seed: int, logger) -> tuple[dict, list, float]:
    """One seed: DQN on the images for ``config.dqn.frames`` steps (``--frames``), then the greedy tests."""
    started = time.perf_counter()
    torch.manual_seed(seed)
    device = torch.device(config.device)
    base = StereoNavEnv(config.env.replace(from_pixels=True), batch_size=[config.dqn.envs], seed=seed, device=device)
    # InitTracker: what TorchRL's collectors expect beside a module policy (is_init).
    env = TransformedEnv(base, Compose(InitTracker(), image_pipeline(config.downsample), RewardScaling(0.0, 1e-3)))
    value_net = nn.Sequential(
        ConvNet(num_cells=[16, 32, 32], kernel_sizes=[5, 3, 3], strides=[2, 2, 2], device=device),
        MLP(out_features=base.config.num_actions, num_cells=[128], device=device),
    )
    value_net(env.reset()["pixels"])  # materialise the lazy layers before the target copy
    q_module, curve = train_dqn(env, value_net, ["pixels"], config.dqn, logger=logger, progress=config.progress,
                                prefix=f"seed{seed}/")  # fmt: skip
    train_seconds = time.perf_counter() - started
    # A fresh image pipeline: the tests keep its 2 x 60 x 80 observations, not the images.
    result = test_network(base.config, q_module, config.eval, observation_transform=image_pipeline(config.downsample))
    return result, curve, train_seconds


METHOD = "torchrl DQNLoss + QValueActor, CNN on both images (2 x 60 x 80)"


def fixed_mmap_threshold() -> None:
    """Lets glibc give the images' memory back: the greedy tests render 100 starts' images,
    about 100 MB a step, and glibc's dynamic mmap threshold then keeps every freed block on
    its heap. One seed's 200-step tests grew to 24 GB and were killed for memory on this
    24-GB machine; with a fixed 1-MiB threshold (``mallopt(M_MMAP_THRESHOLD)``) the same
    rollout peaks at 3.1 GB. Elsewhere than glibc this does nothing."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6").mallopt(-3, 1 << 20)  # M_MMAP_THRESHOLD = -3
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> dict:
    # --resume trains the unfinished seeds, as in dqn_features.py.
    fixed_mmap_threshold()
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="dqn_pixels",
                                        keep_on_resume=True, replays_logs=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    results = run_seeds(config, run_dir, lambda seed: train_and_test(config, seed, logger), method=METHOD,
                        title="DQN on stereo pixels", logger=logger)  # fmt: skip
    print(summary_line(headline(results["summary"], results["runs"]), seeds=len(results["runs"]),
                       seconds=results["wall_seconds"]))  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
