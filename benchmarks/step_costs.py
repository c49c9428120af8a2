"""Where a learning step's time goes, for R runs of B robots.

Runs ``OnlineTrainer.run`` for ``--steps`` loop steps after a warm-up, once
timed and once under ``cProfile``, and reports the profiled share of each part
of the loop (the functions the loop calls, by their cumulative time): the env
step with auto-resets, the partial resets alone, the policy, the Q(lambda)
update, the trigger's bookkeeping and the splits. Profiling inflates the
absolute times; the shares and the unprofiled ms/step are what to read. Writes JSON.

    python benchmarks/step_costs.py --out results/step_costs.json --runs 64 --robots 1
"""

from __future__ import annotations

import cProfile
import pstats
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import ExperimentConfig  # noqa: E402
from torchrl_stereonav.envs import StereoNavConfig  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer  # noqa: E402

# (part, file suffix, function name) of the loop's calls.
PARTS = (
    ("env step_and_maybe_reset", "envs/common.py", "step_and_maybe_reset"),
    ("  of which partial resets", "envs/common.py", "reset"),
    ("policy (TabularQ, PaperExploration)", "tensordict/nn/sequence.py", "forward"),
    ("Watkins Q(lambda) update", "tabular/qlambda.py", "update"),
    ("trigger: lists, loops", "statemap/triggers.py", "observe"),
    ("splits and followers", "statemap/triggers.py", "split"),
    ("episode bookkeeping", "torchrl_stereonav/training.py", "_count"),
)


@dataclass
class Config(ExperimentConfig):
    """Step costs (``--agent.x`` / ``--env.x`` change the measured settings; the seeds are 0..R-1)."""

    env: StereoNavConfig = field(default_factory=lambda: StereoNavConfig(column_features=False))
    out: Path = field(default=Path("results/step_costs.json"), metadata={"help": "JSON output"})
    runs: int = field(default=64, metadata={"help": "R (0: an env without a run dimension)"})
    robots: int = field(default=1, metadata={"help": "B, robots per run"})
    warmup: int = field(default=3000, metadata={"help": "loop steps before measuring"})
    steps: int = field(default=500, metadata={"help": "loop steps measured"})


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    batch = [args.runs, args.robots] if args.runs else [args.robots]
    env = StereoNavEnv(args.env, batch_size=batch, seed=list(range(args.runs)) if args.runs else 0)
    trainer = OnlineTrainer(env, args.agent)
    trainer.run(frames=args.warmup * args.robots)
    start = time.perf_counter()
    trainer.run(frames=args.steps * args.robots)
    ms_per_step = (time.perf_counter() - start) / args.steps * 1e3
    profile = cProfile.Profile()
    profile.enable()
    trainer.run(frames=args.steps * args.robots)
    profile.disable()
    stats = pstats.Stats(profile).stats
    total = sum(v[3] for k, v in stats.items() if k[2] == "run" and k[0].endswith("training.py"))
    parts = {}
    for name, suffix, function in PARTS:
        seconds = sum(v[3] for k, v in stats.items() if k[0].endswith(suffix) and k[2] == function)
        parts[name] = {"share": seconds / total, "profiled_ms_per_step": seconds / args.steps * 1e3}
    result = {
        "benchmark": "step_costs",
        "batch_size": batch,
        "warmup_steps": args.warmup,
        "steps": args.steps,
        "ms_per_step": ms_per_step,
        "profiled_ms_per_step": total / args.steps * 1e3,
        "parts": parts,
    }
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
