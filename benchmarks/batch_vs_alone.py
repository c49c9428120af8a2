"""Seeds trained as one program against the same seeds trained one at a time, over whole runs.

For each stacked learner (``DQNTrainer``, ``PPOTrainer``, ``QLambdaTrainer`` at their default
budgets), ``--seeds`` are trained once as one batch and once each alone; every seed then takes
the greedy tests from the same fixed starts. Over the first updates the two agree to float
rounding (``tests/test_neural.py``); over a whole run the rounding differences grow into other
trajectories, so what must agree is the summary over seeds. Writes, per learner, both
summaries (caught share and steps against the oracle: mean with a 95% interval), the per-seed
figures, the difference of the means with its 95% interval (``stats.difference_ci``: it should
hold 0) and both training times.

    python benchmarks/batch_vs_alone.py --out results/batch_vs_alone.json
"""

from __future__ import annotations

import copy
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


from benchmarks._stamp import stamp  # noqa: E402
from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import EvalConfig, check_int, check_seeds  # noqa: E402
from torchrl_stereonav.neural import DQNConfig, DQNTrainer, PPOConfig, PPOTrainer, QLambdaConfig, QLambdaTrainer  # noqa: E402
from torchrl_stereonav.stats import BOUNDS, difference_ci, figure_ci  # noqa: E402
from torchrl_stereonav.neural.experiment import greedy_tests  # noqa: E402

LEARNERS = {"dqn": (DQNTrainer, DQNConfig), "ppo": (PPOTrainer, PPOConfig), "qlambda": (QLambdaTrainer, QLambdaConfig)}
FIGURES = ("success_rate", "steps_ratio_to_oracle")


@dataclass
class Args:
    """Options of the batch-against-alone benchmark."""

    out: Path = field(default=Path("results/batch_vs_alone.json"), metadata={"help": "the JSON to write"})
    seeds: tuple[int, ...] = field(default=tuple(range(8)), metadata={"help": "run seeds"})
    learners: tuple[str, ...] = field(default=tuple(LEARNERS), metadata={"help": "which stacked learners"})
    frames: int | None = field(default=None, metadata={"help": "steps per seed (default: each learner's own)"})
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        if len(self.seeds) < 2:
            raise ValueError(f"seeds must hold at least 2 seeds (an interval over seeds), got {list(self.seeds)}")
        unknown = sorted(set(self.learners) - set(LEARNERS))
        if unknown:
            raise ValueError(f"learners must be among {sorted(LEARNERS)}, got {unknown}")
        if self.frames is not None:
            check_int("frames", self.frames, 1)


def train_and_test(trainer_class, config, seeds, args: Args) -> tuple[list[dict], float]:
    """Trains ``seeds`` as one program; returns each seed's test figures and the training time."""
    env = StereoNavConfig()
    trainer = trainer_class(env, config, seeds=seeds)
    started = time.perf_counter()
    trainer.run()
    seconds = time.perf_counter() - started
    tests = greedy_tests(copy.deepcopy(trainer.policy()).cpu(), env, args.eval)
    return [{name: test[name] for name in FIGURES} for test in tests], seconds


def compare(batch: list[dict], alone: list[dict]) -> dict:
    """Both summaries of each figure and the difference of their means."""
    out = {}
    for name in FIGURES:
        a, b = [r[name] for r in batch], [r[name] for r in alone]
        pairs = [(x, y) for x, y in zip(a, b) if x is not None and y is not None]
        out[name] = {"batch": figure_ci(name, a), "alone": figure_ci(name, b),
                     "difference": difference_ci([x for x, _ in pairs], [y for _, y in pairs], bounds=BOUNDS.get(name)),
                     "per_seed_batch": a, "per_seed_alone": b}  # fmt: skip
        d = out[name]["difference"]
        out[name]["agree"] = d["ci95_low"] <= 0.0 <= d["ci95_high"]
    return out


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Args, argv, description=__doc__.splitlines()[0])
    result = {"benchmark": "batch_vs_alone", **stamp(), "seeds": list(args.seeds),
              "test_set": {"starts": args.eval.starts, "seed": args.eval.seed}, "learners": {}}  # fmt: skip
    for name in args.learners:
        trainer_class, config_class = LEARNERS[name]
        config = config_class() if args.frames is None else config_class().replace(frames=args.frames)
        batch, batch_seconds = train_and_test(trainer_class, config, args.seeds, args)
        alone, alone_seconds = [], 0.0
        for seed in args.seeds:
            (figures,), seconds = train_and_test(trainer_class, config, [seed], args)
            alone.append(figures)
            alone_seconds += seconds
        result["learners"][name] = {"frames_per_seed": config.frames, **compare(batch, alone),
                                    "batch_train_seconds": batch_seconds, "alone_train_seconds": alone_seconds}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
