"""Learning-loop throughput with runs as a batch dimension (issue: one learner, many runs).

Measures ``OnlineTrainer.run`` in learning steps per second (robot-steps of all
runs per second), side by side in one run:

* one run, B = 1 (the paper's setting), with the default observation and with
  ``StereoNavConfig(column_features=False)``, beside the same pipeline without a
  learner (env steps and policy calls only: the ceiling of any loop built on them),
  and TorchRL's floor of that pipeline: a trivial env, a pass-through transform
  and a two-module policy that compute nothing, through the same calls;
* R runs of B = 1 (seeds 0..R-1, the Figure 6 settings) as one batch: the
  aggregate rate and its ratio to the single-run rate (target >= 8);
* one run, B = 4096, against the env alone (``step_and_maybe_reset`` with
  random actions, no learner) at B = 4096 (target: loop >= 1/3 of it);
* the 320-segment / 70-cell cost ratio at B = 1 and B = 4096 (target <= 1.5);
* optionally (``--figure6``) the Figure 6 recipe with ``--seeds 0-63`` end to
  end: 400 episodes and 100 greedy tests per seed (target < 90 s), with
  ``--workers`` ``--figure6-workers`` (default 2: this machine's cores) and in one
  process, whose per-seed rows must be identical.

Each rate is the median of ``--repeats`` windows after a warm-up (the first
episodes and splits). Writes JSON.

    python benchmarks/learner.py --out results/learner.json --figure6
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.envs import Transform, TransformedEnv

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.env_throughput import TrivialEnv, env_loop, timed  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import AgentConfig, ExperimentConfig  # noqa: E402
from torchrl_stereonav.envs import StereoNavConfig  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer  # noqa: E402

TARGET_B1 = 3000  # learning steps/s of one run at B = 1 (the figure)


@dataclass
class Config(ExperimentConfig):
    """The loop benchmark (``--agent.x`` / ``--env.x`` change the measured settings; default the paper's)."""

    out: Path = field(default=Path("results/learner.json"), metadata={"help": "JSON output"})
    runs: int = field(default=64, metadata={"help": "R of the runs-as-a-batch row"})
    big_batch: int = field(default=4096, metadata={"help": "B of the one-run big-batch row"})
    steps_b1: int = field(default=3000, metadata={"help": "loop steps per window at B=1"})
    steps_runs: int = field(default=600, metadata={"help": "loop steps per window for the R runs"})
    steps_big: int = field(default=40, metadata={"help": "loop steps per window at the big batch"})
    repeats: int = field(default=3, metadata={"help": "windows per rate (the median is reported)"})
    figure6: bool = field(default=False, metadata={"help": "also time the Figure 6 recipe on seeds 0-63"})
    figure6_out: Path = field(default=Path("runs/figure6_seeds_0_63"), metadata={"help": "its output directory"})
    figure6_workers: int = field(default=2, metadata={"help": "--workers of the timed Figure 6 run"})


def loop_rate(batch_size: tuple, env_config: StereoNavConfig, agent: AgentConfig, steps: int, repeats: int) -> float:
    """Median learning steps per second (robot-steps) over ``repeats`` windows of ``steps`` loop steps."""
    runs = batch_size[0] if len(batch_size) == 2 else None
    env = StereoNavEnv(env_config, batch_size=batch_size, seed=list(range(runs)) if runs else 0)
    trainer = OnlineTrainer(env, agent)
    robots = trainer.robots
    trainer.run(frames=max(steps // 10, 1) * robots)  # warm-up: first episodes, first splits
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        trainer.run(frames=steps * robots)
        rates.append(steps * env.batch_size.numel() / (time.perf_counter() - start))
    rates.sort()
    return rates[len(rates) // 2]


def pipeline_rate(env_config: StereoNavConfig, agent: AgentConfig, steps: int, repeats: int) -> float:
    """One robot through the training pipeline without a learner: ``TransformedEnv(env,
    quantizer).step_and_maybe_reset`` and the ``TensorDictSequential(TabularQ, PaperExploration)``
    policy, steps per second. The ceiling of any learning loop built from them."""
    trainer = OnlineTrainer(StereoNavEnv(env_config, seed=0), agent)
    return policy_loop_rate(trainer.env, trainer.policy, steps, repeats)


def policy_loop_rate(env, policy, steps: int, repeats: int) -> float:
    """Median steps per second of ``td = policy(env.step_and_maybe_reset(td)[1])`` over
    ``repeats`` windows of ``steps`` steps, from ``policy(env.reset())``."""
    td = policy(env.reset())
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            td = policy(env.step_and_maybe_reset(td)[1])
        rates.append(steps / (time.perf_counter() - start))
    rates.sort()
    return rates[len(rates) // 2]


class _PassThrough(Transform):
    """A transform that copies the observation to ``"state_index"``: the quantizer's place, no work."""

    def __init__(self) -> None:
        super().__init__(in_keys=["observation"], out_keys=["state_index"])

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return observation

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec["state_index"] = observation_spec["observation"].clone()
        return observation_spec


class _Constant(TensorDictModuleBase):
    """Writes a constant to ``out_key``: the place of ``TabularQ`` or ``PaperExploration``, no work."""

    def __init__(self, in_key: str, out_key: str, value: torch.Tensor) -> None:
        super().__init__()
        self.in_keys, self.out_keys, self.value = [in_key], [out_key], value

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.value)
        return tensordict


def framework_floor_rate(steps: int, repeats: int) -> float:
    """TorchRL's floor of :func:`pipeline_rate`: ``TransformedEnv(TrivialEnv(), pass-through)
    .step_and_maybe_reset`` and a ``TensorDictSequential`` of two modules that compute nothing,
    steps per second. What is left of a B = 1 step's budget for the env's physics, the
    quantizer, the policy and the learner is ``1 / target - 1 / floor``."""
    env = TransformedEnv(TrivialEnv(), _PassThrough())
    policy = TensorDictSequential(_Constant("state_index", "action_value", torch.zeros(5)),
                                  _Constant("action_value", "action", torch.zeros((), dtype=torch.int64)))  # fmt: skip
    return policy_loop_rate(env, policy, steps, repeats)


def env_alone_rate(env_config: StereoNavConfig, batch: int, calls: int, repeats: int) -> float:
    """The env's ``step_and_maybe_reset`` with random actions and no learner, robot-steps per second."""
    env = StereoNavEnv(env_config, batch_size=[batch], seed=0)
    generator = torch.Generator().manual_seed(0)
    actions = [torch.randint(0, 5, (batch,), generator=generator) for _ in range(16)]
    td = env.reset()
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(calls):
            td["action"] = actions[i % len(actions)]
            td = env.step_and_maybe_reset(td)[1]
        rates.append(calls * batch / (time.perf_counter() - start))
    rates.sort()
    return rates[len(rates) // 2]


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    env, agent = args.env, args.agent
    lean = env.replace(column_features=False)
    fine = dataclasses.replace(agent, n_x=320)
    actions = [torch.tensor(i % 5) for i in range(64)]
    floor = 1.0 / timed(env_loop(TrivialEnv(), actions), seconds=1.0, repeats=5)
    single = {n_x: loop_rate((), env, a, args.steps_b1, args.repeats) for n_x, a in ((10, agent), (320, fine))}
    single_lean = loop_rate((), lean, agent, args.steps_b1, args.repeats)
    pipeline = pipeline_rate(env, agent, args.steps_b1, args.repeats)
    pipeline_floor = framework_floor_rate(args.steps_b1, args.repeats)
    runs = loop_rate((args.runs, 1), env, agent, args.steps_runs, args.repeats)
    big = {n_x: loop_rate((args.big_batch,), env, a, args.steps_big, args.repeats)
           for n_x, a in ((10, agent), (320, fine))}  # fmt: skip
    env_big = env_alone_rate(env, args.big_batch, args.steps_big, args.repeats)
    result = {
        "benchmark": "learner",
        "unit": "learning steps per second (robot-steps of all runs)",
        "trivial_env_floor_steps_per_s": floor,
        "one_run_b1": {"steps_per_s": single[10], "steps_per_s_lean_observation": single_lean,
                       "steps_per_s_320_segments": single[320], "cost_ratio_320_over_70": single[10] / single[320],
                       "pipeline_without_learner_steps_per_s": pipeline,
                       "pipeline_framework_floor_steps_per_s": pipeline_floor,
                       "compute_budget_us_at_target": 1e6 / TARGET_B1 - 1e6 / pipeline_floor,
                       "target_steps_per_s_at_least": TARGET_B1},  # fmt: skip
        "runs_b1": {"runs": args.runs, "aggregate_steps_per_s": runs, "ratio_to_one_run": runs / single[10],
                    "target_ratio_at_least": 8},  # fmt: skip
        "one_run_big_batch": {"batch_size": args.big_batch, "steps_per_s": big[10],
                              "env_alone_steps_per_s": env_big, "fraction_of_env_alone": big[10] / env_big,
                              "steps_per_s_320_segments": big[320], "cost_ratio_320_over_70": big[10] / big[320],
                              "target_fraction_at_least": 1 / 3, "target_cost_ratio_at_most": 1.5},  # fmt: skip
        "torch_threads": torch.get_num_threads(),
        "agent": dataclasses.asdict(agent),
    }
    if args.figure6:
        from recipes import state_map

        timings = {}
        for workers in dict.fromkeys((args.figure6_workers, 1)):  # the timed run, then one process
            out = args.figure6_out if workers == args.figure6_workers else args.figure6_out.with_name(
                args.figure6_out.name + "_one_process")  # fmt: skip
            started = time.perf_counter()
            recipe = state_map.main(["--out", str(out), "--overwrite", "--seeds", "0-63", "--preset", "paper",
                                     "--no-progress", "--workers", str(workers)])  # the paper's Figure 6 settings
            timings[workers] = (time.perf_counter() - started, recipe)
        seconds, recipe = timings[args.figure6_workers]
        result["figure6_seeds_0_63"] = {
            "workers": args.figure6_workers,
            "process_seconds": seconds,
            "recipe_wall_seconds": recipe["wall_seconds"],
            "one_process_seconds": timings[1][0],
            "runs_identical_to_one_process": recipe["runs"] == timings[1][1]["runs"],
            "target_seconds_below": 90,
        }
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
