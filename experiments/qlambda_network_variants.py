"""Watkins Q(lambda) on a network: settings tried, each over seeds on the validation starts.

Each variant is a set of :class:`~torchrl_stereonav.neural.QLambdaConfig` changes from the
recipe's defaults; its seeds train as one program, then every seed takes the greedy tests
from the validation starts (``--eval-seed``, 7: never the test starts of seed 2024). Writes,
per variant, the mean with a 95% interval over seeds of the share caught and the steps
against the oracle, the worst seed, the training time, how often the caught tests took each
action (turn left, turn right, 6, 12 and 24 inches forward; the mean over seeds) and how the
failed tests ended. How ``recipes/qlambda_network.py``'s
defaults were chosen (docs/reproduction.md).

    python experiments/qlambda_network_variants.py --out results/qlambda_network_variants.json
"""

from __future__ import annotations

import copy
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


from benchmarks._stamp import stamp  # noqa: E402
from torchrl_stereonav import StereoNavConfig  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import EvalConfig, check_int, check_seeds  # noqa: E402
from torchrl_stereonav.neural import QLambdaConfig, QLambdaTrainer  # noqa: E402
from torchrl_stereonav.stats import figure_ci  # noqa: E402
from torchrl_stereonav.neural.experiment import greedy_tests  # noqa: E402

PAPER = {"optimizer": "sgd", "lost_credit": "traces", "anneal": False}
"""The paper's Figure 2 on the network: plain steps, the -1 along every trace, a constant step size."""

VARIANTS = {
    "default": {},
    "paper (alpha 0.01)": {**PAPER, "alpha": 0.01},
    "sgd, alpha 0.01": {"optimizer": "sgd", "alpha": 0.01},
    "lost credit along the traces": {"lost_credit": "traces"},
    "constant step size": {"anneal": False},
    "alpha 1e-3": {"alpha": 1e-3},
    "alpha 3e-3": {"alpha": 3e-3},
    "half the frames": {"frames": 44_032},
    "a quarter of the frames": {"frames": 22_016},
    "4 robots a seed": {"envs": 4},
    "16 robots a seed": {"envs": 16},
    "lambda 0.9": {"lam": 0.9},
    "lambda 0": {"lam": 0.0},
    "tanh": {"activation": "tanh"},
    "hidden 128-128": {"hidden": (128, 128)},
}


@dataclass
class Args:
    """Options of the Q(lambda) network variants."""

    out: Path = field(default=Path("results/qlambda_network_variants.json"), metadata={"help": "the JSON to write"})
    seeds: tuple[int, ...] = field(default=tuple(range(8)), metadata={"help": "run seeds, trained as one program"})
    eval_seed: int = field(default=7, metadata={"help": "seed of the validation starts"})
    eval_starts: int = field(default=100, metadata={"help": "validation starts"})
    variants: tuple[str, ...] = field(default=tuple(VARIANTS), metadata={"help": "which variants to run"})
    frames: int | None = field(default=None, metadata={"help": "frames per seed of every variant (default: its own)"})

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_int("eval_starts", self.eval_starts, 1)
        unknown = sorted(set(self.variants) - set(VARIANTS))
        if unknown:
            raise ValueError(f"variants must be among {sorted(VARIANTS)}, got {unknown}")


def run_variant(changes: dict, args: Args) -> dict:
    """Trains the variant's seeds as one program and tests each on the validation starts."""
    env = StereoNavConfig()
    config = QLambdaConfig().replace(**changes)
    if args.frames is not None:
        config = config.replace(frames=args.frames)
    trainer = QLambdaTrainer(env, config, seeds=args.seeds)
    started = time.perf_counter()
    trainer.run()
    seconds = time.perf_counter() - started
    tests = greedy_tests(copy.deepcopy(trainer.policy()).cpu(), env, EvalConfig(starts=args.eval_starts,
                                                                               seed=args.eval_seed))  # fmt: skip
    caught = [t["success_rate"] for t in tests]
    actions = [t["caught_actions"] for t in tests if t["caught_actions"] is not None]
    failures = {kind: sum(t["failures"][kind] for t in tests) for kind in tests[0]["failures"]}
    return {"changes": {k: list(v) if isinstance(v, tuple) else v for k, v in changes.items()},
            "frames_per_seed": trainer.frames, "caught": figure_ci("success_rate", caught), "worst_seed": min(caught),
            "per_seed_caught": caught,
            "caught_actions": [sum(a[k] for a in actions) / len(actions) for k in range(5)] if actions else None,
            "failures": failures,
            "steps_ratio_to_oracle": figure_ci("steps_ratio_to_oracle", [t["steps_ratio_to_oracle"] for t in tests]),
            "train_seconds": seconds}  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Args, argv, description=__doc__.splitlines()[0])
    result = {"experiment": "qlambda_network_variants", **stamp(), "seeds": list(args.seeds),
              "eval_seed": args.eval_seed, "eval_starts": args.eval_starts,
              "variants": {name: run_variant(VARIANTS[name], args) for name in args.variants}}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
