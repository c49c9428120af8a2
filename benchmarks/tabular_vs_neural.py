"""Tabular against neural learners over the same seeds and test starts, in one run.

Each row is a recipe run on ``--seeds`` (every seed's greedy tests from the 100 starts of
seed 2024, against the oracle):

* ``best``: the tabular ``best`` preset (``recipes/state_map.py``), 400 episodes;
* ``dqn_features_equal``, ``ppo_features_equal``, ``qlambda_features_equal``: the stacked DQN,
  PPO and Watkins Q(lambda) on (x_left, d') at the tabular run's mean environment steps per
  seed (rounded up to whole batches);
* ``dqn_features``, ``ppo_features``, ``ppo_pixels``, ``qlambda_features``: DQN, PPO and
  Q(lambda) at their own default budgets (``DQNConfig.frames``, ``PPOConfig.frames``,
  ``QLambdaConfig.frames``), PPO on the features and on the 2 x 80 column profiles of both
  images.

Writes ``--out`` (per row: the caught share, steps / oracle and SPL as mean, 95% interval and
IQM over seeds, the worst seed, the frames per seed and the recipe's wall time; the
performance profile of the caught shares at 0.9, 0.95, 0.99 and 1.0) and ``--figure`` (the
performance profiles). The recipes' own folders go under ``--runs``.

    python benchmarks/tabular_vs_neural.py --out results/tabular_vs_neural.json
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torchrl_stereonav  # noqa: E402, F401

import matplotlib  # noqa: E402

matplotlib.use("Agg")

from recipes import dqn_features, ppo, qlambda_network, state_map  # noqa: E402
from benchmarks._stamp import stamp  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import check_int, check_seeds  # noqa: E402
from torchrl_stereonav.neural import DQNConfig, PPOConfig, QLambdaConfig  # noqa: E402
from torchrl_stereonav.plotting import plot_performance_profile, save_figure  # noqa: E402
from torchrl_stereonav.stats import performance_profile  # noqa: E402

PROFILE = (0.9, 0.95, 0.99, 1.0)
"""Caught shares at which the table reports the fraction of seeds that reach them."""


@dataclass
class Args:
    """Options of the tabular-against-neural table."""

    out: Path = field(default=Path("results/tabular_vs_neural.json"), metadata={"help": "the JSON to write"})
    figure: Path = field(default=Path("docs/figures/tabular_vs_neural.png"), metadata={"help": "the profiles' PNG"})
    runs: Path = field(default=Path("runs/tabular_vs_neural"), metadata={"help": "folder of the recipes' runs"})
    seeds: tuple[int, ...] = field(default=tuple(range(32)), metadata={"help": "run seeds"})
    episodes: int = field(default=400, metadata={"help": "the tabular run's learning episodes"})
    dqn_frames: int = field(default=DQNConfig.frames, metadata={"help": "DQN's own budget, steps per seed"})
    ppo_frames: int = field(default=PPOConfig.frames, metadata={"help": "PPO's own budget, steps per seed"})
    qlambda_frames: int = field(default=QLambdaConfig.frames, metadata={"help": "Q(lambda)'s own budget, steps per seed"})
    eval_starts: int = field(default=100, metadata={"help": "greedy test starts (seed 2024)"})

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_int("episodes", self.episodes, 1)
        check_int("dqn_frames", self.dqn_frames, DQNConfig.frames_per_batch)
        check_int("ppo_frames", self.ppo_frames, PPOConfig.frames_per_batch)
        check_int("qlambda_frames", self.qlambda_frames, QLambdaConfig.envs)
        check_int("eval_starts", self.eval_starts, 1)


def row(results: dict, frames: float) -> dict:
    runs = results["runs"]
    caught = [r["eval_success_rate"] for r in runs]
    summary = results["summary"]
    return {
        "caught": summary["eval_success_rate"],
        "worst_seed_caught": min(caught),
        "steps_ratio_to_oracle": summary["steps_ratio_to_oracle"],
        "spl": summary["spl"],
        "frames_per_seed": frames,
        "profile": dict(zip(map(str, PROFILE), performance_profile(caught, [t - 1e-9 for t in PROFILE]))),
        "per_seed_caught": caught,
        "wall_seconds": results["wall_seconds"],
    }


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Args, argv, description=__doc__.splitlines()[0])
    seeds = [str(s) for s in args.seeds]
    common = ["--no-progress", "--no-figures", "--overwrite", "--eval.starts", str(args.eval_starts)]
    table = {}
    tabular = state_map.main(["--out", str(args.runs / "best"), "--seeds", *seeds, "--episodes", str(args.episodes),
                              *common])  # fmt: skip
    frames = tabular["summary"]["train_frames"]["mean"]
    table["best"] = row(tabular, frames)
    dqn_frames = math.ceil(frames / DQNConfig.frames_per_batch) * DQNConfig.frames_per_batch
    ppo_equal = math.ceil(frames / PPOConfig.frames_per_batch) * PPOConfig.frames_per_batch
    qlambda_equal = math.ceil(frames / QLambdaConfig.envs) * QLambdaConfig.envs
    runs = {
        "dqn_features_equal": (dqn_features, ["--frames", str(dqn_frames)], dqn_frames),
        "ppo_features_equal": (ppo, ["--frames", str(ppo_equal)], ppo_equal),
        "qlambda_features_equal": (qlambda_network, ["--frames", str(qlambda_equal)], qlambda_equal),
        "dqn_features": (dqn_features, ["--frames", str(args.dqn_frames)], args.dqn_frames),
        "ppo_features": (ppo, ["--frames", str(args.ppo_frames)], args.ppo_frames),
        "ppo_pixels": (ppo, ["--frames", str(args.ppo_frames), "--ppo.observation", "pixels"], args.ppo_frames),
        "qlambda_features": (qlambda_network, ["--frames", str(args.qlambda_frames)], args.qlambda_frames),
    }
    for name, (recipe, options, budget) in runs.items():
        results = recipe.main(["--out", str(args.runs / name), "--seeds", *seeds, *options, *common])
        table[name] = row(results, budget)
    result = {"benchmark": "tabular_vs_neural", **stamp(), "seeds": list(args.seeds), "test_set": {"starts": args.eval_starts,
              "seed": 2024}, "table": table}  # fmt: skip
    write_json(args.out, result)
    ax = plot_performance_profile({name: entry["per_seed_caught"] for name, entry in table.items()},
                                  xlabel="fraction of the greedy tests caught (a seed's score)")  # fmt: skip
    ax.set_title(f"performance profiles over {len(args.seeds)} seeds (test set: 100 starts of seed 2024)",
                 fontsize="small")  # fmt: skip
    save_figure(ax.figure, args.figure)
    return result


if __name__ == "__main__":
    main()
