"""DQN on StereoNavEnv's features (x_left, d'), every seed of ``--seeds`` trained as one program.

:class:`~torchrl_stereonav.neural.DQNTrainer`: N stacked 2-64-64-5 MLPs on the env's float
``observation``, one ``StereoNavEnv(batch_size=[N, envs])`` stepped by TorchRL's
``step_and_maybe_reset``, one replay storage with a slot per seed, per-seed target networks
and one fused Adam; seed ``s`` learns what it learns alone. The rewards are the task's over
``catch_reward`` (a catch +1). Then every seed takes the greedy tests from the same fixed,
seeded starts, against the oracle, and the recipe reports the mean, 95% interval and IQM
over seeds. The settings (``--dqn.*``) were chosen on the validation starts (seed 7), never
on the test starts (docs/reproduction.md).

Writes config.json, results.json (``runs``: one entry per seed; ``summary``), networks.pt
(the stacked online networks, ``torch.load(weights_only=True)``), the TorchRL logs
(``train/catches``, ``train/loss``, ``train/epsilon``; ``eval/*`` per seed) and
learning_curve.png to ``--out``. A resume checkpoint is written every ``--checkpoint-seconds``
and on Ctrl-C; ``--resume`` finishes the run with the result of an uninterrupted one.

    python recipes/dqn_features.py --seeds 0-31 --out runs/dqn_features
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402

from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.cli import Interrupt, RunOptions, config_to_dict, run_main, save_atomic, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import EvalConfig, check_device, check_real, check_seeds  # noqa: E402
from torchrl_stereonav.dqn import SUMMARY_KEYS, dqn_results, plot_catches, summary_line  # noqa: E402
from torchrl_stereonav.neural import DQNConfig, DQNTrainer  # noqa: E402
from torchrl_stereonav.stats import summarize  # noqa: E402
from torchrl_stereonav.training import evaluate, evaluation_starts  # noqa: E402

METHOD = "stacked DQN (torchrl_stereonav.neural), MLP on (x_left, d')"


@dataclass
class Config(RunOptions):
    """DQN on the features (each field is a command-line option; env/dqn/eval ones dotted)."""

    out: Path = field(default=Path("runs/dqn_features"), metadata={"help": "output directory"})
    seeds: tuple[int, ...] = field(default=tuple(range(8)), metadata={"help": "run seeds, e.g. 0-31 (one program)"})
    device: str = field(default="cpu", metadata={"help": "torch device of the env's outputs, networks and replay"})
    checkpoint_seconds: float = field(default=60.0, metadata={"help": "seconds between resume checkpoints"})
    env: StereoNavConfig = field(default_factory=StereoNavConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_device("device", self.device)
        check_real("checkpoint_seconds", self.checkpoint_seconds, 0.0, float("inf"))


def train(config: Config, run, logger) -> DQNTrainer:
    """Every seed's DQN, resumed from ``run``'s checkpoint if it has one."""
    trainer = DQNTrainer(config.env, config.dqn, seeds=config.seeds, device=config.device)
    if run.state is not None:
        trainer.load_state_dict(run.state)
        trainer.log_records(logger)  # the CSV logs were removed: replayed, they equal an uninterrupted run's
    saved = time.monotonic()
    with Interrupt() as interrupt:

        def stop() -> bool:
            nonlocal saved
            if interrupt() or time.monotonic() - saved >= config.checkpoint_seconds:
                run.save(trainer.state_dict())
                saved = time.monotonic()
            return interrupt()

        trainer.run(progress=config.progress, logger=logger, stop=stop)
    if interrupt.asked:
        run.interrupted()
        raise KeyboardInterrupt(f"interrupted at {trainer.frames} frames per seed: --resume continues from there")
    return trainer


def main(argv: list[str] | None = None) -> dict:
    config, logger, run = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="dqn_features")
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    trainer = train(config, run, logger)
    train_seconds = time.perf_counter() - started
    out = Path(run.path)
    save_atomic({"seeds": list(config.seeds), "q": trainer.learner.q.state_dict()}, out / "networks.pt")
    starts = evaluation_starts(config.env, config.eval.starts, config.eval.seed)
    policy = copy.deepcopy(trainer.policy()).cpu()  # the tests step a CPU env
    with torch.no_grad():
        tests = evaluate(config.env.replace(float_observation=True), None, policy, starts,
                         max_steps=config.eval.max_steps, ties=config.eval.ties)  # fmt: skip
    records = trainer.records
    runs, curves = [], {}
    for index, (seed, test) in enumerate(zip(config.seeds, tests)):
        curves[seed] = list(zip(records["frames"].tolist(), records["catches"][:, index].tolist()))
        runs.append(dqn_results(METHOD, curves[seed], test, seed=seed, device=config.device))
        for key in ("mean_steps", "success_rate", "steps_ratio_to_oracle", "spl"):
            logger.log_scalar(f"seed{seed}/eval/{key}", test[key], step=trainer.frames)
    if config.figures:
        plot_catches(curves, out / "learning_curve.png", "DQN on (x_left, d') features, seeds as one program")
    results = {"method": METHOD, "seeds": list(config.seeds), "summary": summarize(runs, SUMMARY_KEYS), "runs": runs,
               "train_seconds": train_seconds, "frames_per_second": trainer.frames * len(config.seeds) / train_seconds,
               "wall_seconds": time.perf_counter() - started}  # fmt: skip
    write_json(out / "results.json", results)
    run.complete()
    print(summary_line(results))
    return results


if __name__ == "__main__":
    run_main(main)
