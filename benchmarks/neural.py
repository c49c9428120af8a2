"""The neural learners' speed, side by side with the one-seed-at-a-time reference, in one run.

Rows (one JSON, one machine):

* ``dqn_reference``: the TorchRL pipeline the DQN recipe used to run, one seed after another
  (``torchrl_stereonav.dqn.train_dqn`` at commit 5928f56, the last to have it: a
  ``Collector``, ``TensorDictReplayBuffer``, ``DQNLoss`` and ``SoftUpdate``), run from a
  checkout of that commit given as ``--reference``, for ``--reference-seeds`` seeds at the
  same budget; its per-seed time and frames/s, and the time 32 seeds would take at that rate;
* ``dqn_stacked``: :class:`~torchrl_stereonav.neural.DQNTrainer`, ``--seeds`` seeds as one
  program at the default budget (training time and aggregate frames/s, updates included),
  and the whole recipe as a process (``recipes/dqn_features.py``: imports, training, the
  greedy tests of every seed, results);
* ``ppo_recipe``, ``ppo_pixels_recipe``: ``recipes/ppo.py`` on the features and on pixels,
  ``--seeds`` seeds at its default budget, as processes; ``qlambda_recipe``:
  ``recipes/qlambda_network.py`` the same way;
* ``pixel_env``: ``StereoNavEnv(batch_size=[64])`` stepped by ``step_and_maybe_reset`` with a
  random policy, robot-steps per second, with the network-resolution ``pixels``
  (``pixel_block`` 4x4, 240x4 and 240x1), without pixels, and with the full 320 x 240 render;
* ``cuda``: the stacked DQN's training on a GPU where one exists (else the reason it did not run).

Usage::

    git worktree add /tmp/ref 5928f56
    python benchmarks/neural.py --reference /tmp/ref --out results/neural.json
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402
import torchrl  # noqa: E402

from torchrl_stereonav import StereoNavConfig, StereoNavEnv  # noqa: E402
from benchmarks._stamp import stamp  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import check_int, check_seeds  # noqa: E402
from torchrl_stereonav.neural import DQNConfig, DQNTrainer  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
REFERENCE_COMMIT = "5928f56"
"""The last commit with the one-seed-at-a-time DQN pipeline (``torchrl_stereonav.dqn.train_dqn``)."""



@dataclass
class Args:
    """Options of the neural benchmark."""

    out: Path = field(default=Path("results/neural.json"), metadata={"help": "the JSON to write"})
    seeds: tuple[int, ...] = field(default=tuple(range(32)), metadata={"help": "the stacked learner's seeds"})
    reference: Path | None = field(default=None, metadata={
        "help": f"a checkout of {REFERENCE_COMMIT} (git worktree add /tmp/ref {REFERENCE_COMMIT}): times its "
                "one-seed-at-a-time DQN; none: no reference row"})  # fmt: skip
    reference_seeds: int = field(default=2, metadata={"help": "seeds of the one-at-a-time reference"})
    frames: int = field(default=DQNConfig.frames, metadata={"help": "environment steps per seed"})
    env_steps: int = field(default=400, metadata={"help": "timed steps of each pixel-env row"})
    recipe: bool = field(default=True, metadata={"help": "time the DQN and PPO recipes as processes"})

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_int("reference_seeds", self.reference_seeds, 0)
        check_int("frames", self.frames, 64)
        check_int("env_steps", self.env_steps, 1)


REFERENCE_RUN = """
import json, sys, time
import torch
from torch import nn
from torchrl.envs import Compose, InitTracker, RewardScaling, TransformedEnv
from torchrl.modules import MLP
from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.dqn import StateFeatures, train_dqn
from torchrl_stereonav.neural import DQNConfig

frames, seeds = int(sys.argv[1]), int(sys.argv[2])
config = DQNConfig(loss="l2", eps_fraction=0.5, frames=frames)
times = []
for seed in range(seeds):
    torch.manual_seed(seed)
    started = time.perf_counter()
    base = StereoNavEnv(batch_size=[8], seed=seed)
    env = TransformedEnv(base, Compose(InitTracker(), RewardScaling(loc=0.0, scale=1e-3)))
    net = nn.Sequential(StateFeatures(320), MLP(in_features=2, out_features=5, num_cells=[64, 64]))
    train_dqn(env, net, ["physical_state"], config)
    times.append(time.perf_counter() - started)
print(json.dumps(times))
"""
"""The reference's timing, run in the reference tree: TorchRL ``DQNLoss``'s L2 loss, epsilon
annealed over half the frames, a tanh MLP (TorchRL's ``MLP`` default), 8 robots a seed."""


def reference(tree: Path, frames: int, seeds: int) -> dict:
    """The one-seed-at-a-time TorchRL pipeline of the reference tree, timed per seed (a process
    of its own, importing the reference's package)."""
    import os

    env = {**os.environ, "PYTHONPATH": str(tree)}
    for args in (("64", "1"), (str(frames), str(seeds))):  # a first short run fills the tree's JIT cache
        done = subprocess.run([sys.executable, "-c", REFERENCE_RUN, *args], capture_output=True, text=True, cwd=tree,
                              env=env)  # fmt: skip
        if done.returncode:
            raise RuntimeError(f"the reference failed: {done.stderr[-2000:]}")
    times = json.loads(done.stdout.strip().splitlines()[-1])
    per_seed = sum(times) / len(times)
    return {"tree": str(tree), "commit": REFERENCE_COMMIT, "seeds": seeds, "frames_per_seed": frames,
            "seconds_per_seed": times, "frames_per_second": frames / per_seed,
            "projected_32_seeds_seconds": 32 * per_seed}  # fmt: skip


def stacked(frames: int, seeds: tuple[int, ...], device: str = "cpu") -> dict:
    """The stacked DQN's training, timed."""
    config = DQNConfig(frames=frames)
    trainer = DQNTrainer(StereoNavConfig(), config, seeds=seeds, device=device)
    started = time.perf_counter()
    trainer.run()
    if device != "cpu":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - started
    return {"device": device, "seeds": len(seeds), "frames_per_seed": trainer.frames, "updates": trainer.updates,
            "train_seconds": seconds, "frames_per_second": trainer.frames * len(seeds) / seconds}  # fmt: skip


def recipe_process(recipe: str, seeds: tuple[int, ...], *options: str) -> dict:
    """``recipes/{recipe}.py`` as a process on ``seeds``, wall time and its summary line."""
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, str(ROOT / "recipes" / f"{recipe}.py"), "--out", f"{folder}/run", "--seeds",
                   ",".join(map(str, seeds)), *options, "--no-progress", "--no-figures"]  # fmt: skip
        started = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
        seconds = time.perf_counter() - started
        if done.returncode:
            raise RuntimeError(f"the recipe failed: {done.stderr[-2000:]}")
        summary = done.stdout.strip().splitlines()[-1]
    command = " ".join(command[1:]).replace(folder, "TMP").replace(str(ROOT) + "/", "")
    return {"command": command, "process_seconds": seconds, "summary": summary}


def pixel_env(steps: int) -> dict:
    """Robot-steps per second of a 64-robot env with a random policy, per observation kind."""
    rows = {}
    kinds = {"pixels_4x4": {"pixel_block": (4, 4)}, "pixels_240x4": {"pixel_block": (240, 4)},
             "pixels_240x1": {"pixel_block": (240, 1)}, "features": {},
             "full_render_320x240": {"from_pixels": True}}  # fmt: skip
    for name, options in kinds.items():
        env = StereoNavEnv(batch_size=[64], seed=0, column_features=False, **options)
        td = env.reset()
        generator = torch.Generator().manual_seed(0)
        timed = steps if name != "full_render_320x240" else max(1, steps // 10)
        warmup = min(20, timed)
        for i in range(timed + warmup):
            if i == warmup:
                started = time.perf_counter()
            td.set("action", torch.randint(0, 5, (64,), generator=generator))
            _, td = env.step_and_maybe_reset(td)
        seconds = time.perf_counter() - started
        shape = list(env.observation_spec["pixels"].shape[1:]) if "pixel_block" in options else None
        rows[name] = {"robot_steps_per_second": 64 * timed / seconds, "pixels_shape": shape}
    return rows


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Args, argv, description=__doc__.splitlines()[0])
    result = {
        "benchmark": "neural", **stamp(),
        "machine": {"processor": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
                    "torch": torch.__version__, "torchrl": torchrl.__version__},  # fmt: skip
        "pixel_env": pixel_env(args.env_steps),
        "dqn_stacked": stacked(args.frames, args.seeds),
    }
    if args.recipe:
        result["dqn_recipe"] = recipe_process("dqn_features", args.seeds, "--frames", str(args.frames))
        result["ppo_recipe"] = recipe_process("ppo", args.seeds)
        result["ppo_pixels_recipe"] = recipe_process("ppo", args.seeds, "--ppo.observation", "pixels")
        result["qlambda_recipe"] = recipe_process("qlambda_network", args.seeds)
    if args.reference is not None:
        result["dqn_reference"] = reference(args.reference, args.frames, args.reference_seeds)
    if torch.cuda.is_available():
        result["cuda"] = stacked(args.frames, args.seeds, device="cuda")
    else:
        result["cuda"] = {"skipped": "torch.cuda.is_available() is False on this machine"}
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
