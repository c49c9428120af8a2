"""The paper's learner on a network: Watkins Q(lambda) on an MLP over (x_left, d'), every seed
of ``--seeds`` trained as one program.

:class:`~torchrl_stereonav.neural.QLambdaTrainer`: N stacked 2-64-64-5 MLPs on the env's
float ``observation``, the paper's action rule (greedy 0.8, actions with negative values
avoided) from each seed's exploration stream, and one online Watkins Q(lambda) step per
robot-step with a trace per parameter and robot, on one
``StereoNavEnv(batch_size=[N, envs])``; seed ``s`` learns what it learns alone. The rewards
are the task's over ``catch_reward`` (a catch +1). Then every seed takes the greedy tests
from the same fixed, seeded starts, against the oracle, and the recipe reports the mean,
95% interval and IQM over seeds. The settings (``--qlambda.*``) were chosen on the
validation starts (seed 7), never on the test starts (docs/reproduction.md).

Writes config.json, results.json (``runs``: one entry per seed; ``summary``), networks.pt
(the stacked networks, ``torch.load(weights_only=True)``), the TorchRL logs
(``train/catches``, ``train/loss``; ``eval/*`` per seed) and learning_curve.png to
``--out``. A resume checkpoint is written every ``--checkpoint-seconds`` and on Ctrl-C;
``--resume`` finishes the run with the result of an uninterrupted one.

    python recipes/qlambda_network.py --seeds 0-31 --out runs/qlambda_network
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

from torchrl_stereonav.cli import StackedOptions, config_to_dict, run_main, start_run  # noqa: E402
from torchrl_stereonav.neural import QLambdaConfig, QLambdaTrainer  # noqa: E402
from torchrl_stereonav.neural.experiment import run_stacked  # noqa: E402
from torchrl_stereonav.stats import headline, summary_line  # noqa: E402

METHOD = "stacked Watkins Q(lambda) (torchrl_stereonav.neural), MLP on (x_left, d')"


@dataclass
class Config(StackedOptions):
    """Watkins Q(lambda) on a network (each field is a command-line option; env/qlambda/eval ones dotted)."""

    out: Path = field(default=Path("runs/qlambda_network"), metadata={"help": "output directory"})
    qlambda: QLambdaConfig = field(default_factory=QLambdaConfig)

    @property
    def learner(self) -> QLambdaConfig:
        return self.qlambda


def main(argv: list[str] | None = None) -> dict:
    config, logger, run = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="qlambda_network")
    print(f"config: {config_to_dict(config)}")
    trainer = QLambdaTrainer(config.env, config.qlambda, seeds=config.seeds, device=config.device)
    results = run_stacked(config, trainer, run, logger, method=METHOD,
                          title="Watkins Q(lambda) on an MLP, seeds as one program")  # fmt: skip
    print(summary_line(headline(results["summary"], results["runs"]), seeds=len(results["runs"]),
                       seconds=results["wall_seconds"]))  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
