"""Soak run: 10^6 learning steps at B=64, peak memory at 10^5 and 10^6 steps.

The experience lists are fixed-size grids, traces live within an episode, the
replay buffer has a fixed capacity: memory must stay flat once the run is warm.
Peak resident memory (``ru_maxrss``) is read at 10^5 and at 10^6 learning steps.

    python benchmarks/soak.py --out results/soak.json
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torchrl_stereonav.cli import write_json  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer  # noqa: E402


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[10**5, 10**6])
    parser.add_argument("--buffer", type=int, default=100_000, help="replay buffer capacity")
    args = parser.parse_args(argv)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.buffer))
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[args.batch], seed=0), replay_buffer=buffer)
    readings, start = [], time.perf_counter()
    for target in args.checkpoints:
        trainer.run(frames=target - trainer.frames)
        readings.append({
            "learning_steps": trainer.frames,
            "peak_rss_mib": peak_mib(),
            "num_cells": trainer.quantizer.num_cells,
            "live_traces": trainer.learner.live_traces,
            "buffer_len": len(buffer),
            "episodes": trainer.episodes,
            "seconds": time.perf_counter() - start,
        })  # fmt: skip
    growth = readings[-1]["peak_rss_mib"] / readings[0]["peak_rss_mib"] - 1
    result = {"benchmark": "soak", "batch_size": args.batch, "readings": readings,
              "peak_growth_fraction": growth, "target_growth_at_most": 0.10}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
