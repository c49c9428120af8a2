"""StereoNavEnv throughput against a vectorized-numpy reference and TorchRL's floor.

Measures, in one run and on one machine:

* env steps/s (``env.step`` + ``step_mdp``, robots x calls per second) of
  :class:`~torchrl_stereonav.envs.StereoNavEnv` for each batch size, with and
  without pixels, beside :class:`benchmarks.numpy_reference.NumpyStereoNav`
  doing the same step with no framework around it;
* at B=1, the cost of one ``env.step`` (and of ``env.step`` + ``step_mdp``) for
  StereoNavEnv and for a trivial ``EnvBase`` that returns constant tensors
  (TorchRL's own floor);
* 64 robots under TorchRL's ``Collector`` with a random policy: the env's own
  ``batch_size=[64]`` beside ``SerialEnv`` / ``ParallelEnv`` of 2 workers x 32
  robots, buffered (TorchRL's default) and with ``use_buffers=False``.

Each figure is the median of ``--repeats`` timed windows of at least
``--seconds`` each. Usage::

    python benchmarks/env_throughput.py --out results/env_throughput.json
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import tensordict
import torch
import torchrl
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._stamp import stamp  # noqa: E402
from benchmarks.numpy_reference import NumpyStereoNav  # noqa: E402
from torchrl_stereonav.cli import write_json  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402


class TrivialEnv(EnvBase):
    """The framework floor: one observation, constant tensors, nothing computed."""

    def __init__(self) -> None:
        super().__init__(batch_size=())
        self.observation_spec = Composite(observation=Unbounded(shape=(1,)))
        self.action_spec = Categorical(5, shape=())
        self.reward_spec = Unbounded(shape=(1,))

    def _reset(self, tensordict=None):
        return TensorDict({"observation": torch.zeros(1)}, [])

    def _step(self, tensordict):
        flag = torch.zeros(1, dtype=torch.bool)
        return TensorDict(
            {"observation": torch.zeros(1), "reward": torch.zeros(1), "done": flag, "terminated": flag},
            [],
        )

    def _set_seed(self, seed):
        return None


def timed(fn, *, seconds: float, repeats: int, min_calls: int = 3) -> float:
    """Median seconds per call of ``fn(i)`` over ``repeats`` windows."""
    fn(0)  # warm-up
    per_call = []
    for _ in range(repeats):
        calls, start = 0, time.perf_counter()
        while calls < min_calls or time.perf_counter() - start < seconds:
            fn(calls)
            calls += 1
        per_call.append((time.perf_counter() - start) / calls)
    return statistics.median(per_call)


def env_loop(env: EnvBase, actions: list[torch.Tensor], with_step_mdp: bool = True):
    state = {"td": env.reset()}

    def call(i: int) -> None:
        td = state["td"]
        td["action"] = actions[i % len(actions)]
        td = env.step(td)
        if with_step_mdp:
            state["td"] = step_mdp(td)
        else:  # the same input again, without the "next" entry step() added
            del td["next"]

    return call


def throughput(batch: int, pixels: bool, seconds: float, repeats: int) -> dict:
    env = StereoNavEnv(batch_size=(batch,) if batch > 1 else (), seed=0, from_pixels=pixels,
                       max_episode_steps=10**9)  # fmt: skip
    env.reset()
    generator = torch.Generator().manual_seed(0)
    actions = [torch.randint(0, 5, env.batch_size, generator=generator) for _ in range(64)]
    torch_s = timed(env_loop(env, actions), seconds=seconds, repeats=repeats)
    reference = NumpyStereoNav(
        env.config,
        env.pose.reshape(-1, 3).numpy().copy(),
        env.target_position.reshape(-1, 2).numpy().copy(),
    )
    np_actions = [a.reshape(-1).numpy() for a in actions]
    numpy_s = timed(lambda i: reference.step(np_actions[i % 64]), seconds=seconds, repeats=repeats)
    return {
        "batch_size": batch,
        "pixels": pixels,
        "torchrl_env_steps_per_s": batch / torch_s,
        "numpy_reference_steps_per_s": batch / numpy_s,
        "ratio_torchrl_over_numpy": numpy_s / torch_s,
    }


def floor(seconds: float, repeats: int) -> dict:
    trivial, stereo = TrivialEnv(), StereoNavEnv(seed=0, max_episode_steps=10**9)
    actions = [torch.tensor(i % 5) for i in range(64)]
    out = {}
    for with_mdp, name in ((False, "step"), (True, "step_and_step_mdp")):
        t_trivial = timed(env_loop(trivial, actions, with_mdp), seconds=seconds, repeats=repeats)
        t_stereo = timed(env_loop(stereo, actions, with_mdp), seconds=seconds, repeats=repeats)
        out[name] = {
            "trivial_env_us": t_trivial * 1e6,
            "stereo_nav_env_us": t_stereo * 1e6,
            "ratio_to_floor": t_stereo / t_trivial,
        }
    return out


WRAPPERS = ("native", "serial_buffered", "serial_no_buffers", "parallel_buffered", "parallel_no_buffers")


def wrappers(seconds: float, repeats: int, names=WRAPPERS, robots: int = 64, workers: int = 2) -> dict:
    """Collector frames/s of ``robots`` robots: native batch against TorchRL's batched wrappers."""
    from functools import partial

    from torchrl.collectors import Collector
    from torchrl.envs import ParallelEnv, SerialEnv

    frames = robots * 50
    kinds = {
        "native": lambda: StereoNavEnv(batch_size=[robots], seed=0),
        "serial_buffered": lambda: SerialEnv(workers, partial(StereoNavEnv, batch_size=[robots // workers])),
        "serial_no_buffers": lambda: SerialEnv(
            workers, partial(StereoNavEnv, batch_size=[robots // workers]), use_buffers=False
        ),
        "parallel_buffered": lambda: ParallelEnv(workers, partial(StereoNavEnv, batch_size=[robots // workers])),
        "parallel_no_buffers": lambda: ParallelEnv(
            workers, partial(StereoNavEnv, batch_size=[robots // workers]), use_buffers=False
        ),
    }
    out = {}
    for name in names:
        env = kinds[name]()
        env.set_seed(0)
        collector = Collector(env, None, frames_per_batch=frames, total_frames=-1)
        batches = iter(collector)
        next(batches)  # warm-up (and worker start-up)
        rates = []
        for _ in range(repeats):
            count, start = 0, time.perf_counter()
            while count == 0 or time.perf_counter() - start < seconds:
                count += next(batches).numel()
            rates.append(count / (time.perf_counter() - start))
        collector.shutdown()
        out[name] = statistics.median(rates)
    return {"robots": robots, "workers": workers, "collector_frames_per_s": out}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--pixel-batch-sizes", type=int, nargs="*", default=[1, 64, 1024, 4096])
    parser.add_argument("--seconds", type=float, default=1.0, help="length of one timed window")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--wrappers", nargs="*", choices=WRAPPERS, default=list(WRAPPERS),
                        help="the Collector rows: the native batch and TorchRL's batched wrappers")
    args = parser.parse_args(argv)
    rows = [throughput(b, False, args.seconds, args.repeats) for b in args.batch_sizes]
    rows += [throughput(b, True, args.seconds, args.repeats) for b in args.pixel_batch_sizes]
    result = {
        "benchmark": "env_throughput", **stamp(),
        "unit": "env steps per second (robots x env.step calls per second, with step_mdp)",
        "rows": rows,
        "b1_framework_floor": floor(args.seconds, args.repeats),
        "wrappers": wrappers(args.seconds, args.repeats, args.wrappers),
        "targets": {
            "b4096_ratio_torchrl_over_numpy_at_least": 1.0,
            "b1_step_ratio_to_trivial_env_at_most": 3.0,
        },
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
            "tensordict": tensordict.__version__,
            "numpy": np.__version__,
        },
        "settings": {"seconds": args.seconds, "repeats": args.repeats},
    }
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
