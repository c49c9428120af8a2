"""PPO (TorchRL's ClipPPOLoss and GAE) on the features or on pixels, every seed as one program.

:class:`~torchrl_stereonav.neural.PPOTrainer`: N stacked actor and critic MLPs, one
``StereoNavEnv(batch_size=[N, envs])``, advantages normalised per seed, each seed's actions
and minibatches from its own streams; seed ``s`` learns what it learns alone. The networks
read the float ``observation`` (x_left, d') or, with ``--ppo.observation pixels``, the env's
network-resolution images (``--env.pixel_block``, by default here the 2 x 80 column profile
of both cameras: ``(240, 4)``). Then every seed takes the greedy tests (the actor's most
likely action) from the same fixed, seeded starts, against the oracle; mean, 95% interval and
IQM over seeds. Settings were chosen on the validation starts (seed 7), never on the test
starts (docs/reproduction.md).

Writes config.json, results.json, networks.pt, the TorchRL logs (``train/catches``,
``train/loss``; ``eval/*`` per seed) and learning_curve.png to ``--out``; ``--resume``
finishes an interrupted run with the result of an uninterrupted one.

    python recipes/ppo.py --seeds 0-31 --out runs/ppo
    python recipes/ppo.py --seeds 0-31 --ppo.observation pixels --out runs/ppo_pixels
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

from torchrl_stereonav.cli import StackedOptions, config_to_dict, run_main, start_run  # noqa: E402
from torchrl_stereonav.stats import headline, summary_line  # noqa: E402
from torchrl_stereonav.neural import PPOConfig, PPOTrainer  # noqa: E402
from torchrl_stereonav.neural.experiment import run_stacked  # noqa: E402

PIXEL_BLOCK = (240, 4)
"""The pixel learner's images: both cameras' 80 block columns of 4 x 240 pixels each, which the
networks read as their :class:`~torchrl_stereonav.neural.stacked.ColumnProfile` (162 inputs).
The rows never enter the state (the paper's x_left and d' are columns), and a far target,
about 1.5 block columns wide, stays visible as a grey level of the area average."""


@dataclass
class Config(StackedOptions):
    """PPO (each field is a command-line option; env/ppo/eval ones dotted)."""

    out: Path = field(default=Path("runs/ppo"), metadata={"help": "output directory"})
    ppo: PPOConfig = field(default_factory=PPOConfig)

    @property
    def learner(self) -> PPOConfig:
        return self.ppo

    def __post_init__(self) -> None:
        if self.ppo.observation == "pixels" and self.env.pixel_block is None:
            self.env = self.env.replace(pixel_block=PIXEL_BLOCK)
        super().__post_init__()


def main(argv: list[str] | None = None) -> dict:
    config, logger, run = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="ppo")
    print(f"config: {config_to_dict(config)}")
    trainer = PPOTrainer(config.env, config.ppo, seeds=config.seeds, device=config.device)
    what = "pixels" if config.ppo.observation == "pixels" else "(x_left, d')"
    results = run_stacked(config, trainer, run, logger, method=f"stacked PPO (ClipPPOLoss + GAE), MLPs on {what}",
                          title=f"PPO on {what}, seeds as one program")  # fmt: skip
    print(summary_line(headline(results["summary"], results["runs"]), seeds=len(results["runs"]),
                       seconds=results["wall_seconds"]))  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
