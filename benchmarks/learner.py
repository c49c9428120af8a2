"""Learning-loop speed of the compiled core, side by side with a plain-Python reference.

One run of this script writes one JSON with, on this machine:

* ``plain_python``: the same task and learner written plainly in Python
  (``benchmarks/plain_python.py``, one seed after another): the row to beat;
* ``fused_runs``: 64 runs of B = 1 x 400 episodes, best preset, through the fused loop
  (``OnlineTrainer.run``, its default threads: one per CPU, here 2): training time and
  aggregate learning steps/s, and its ratio to the plain-Python row;
* ``fused_runs_one_thread``: the same on one thread (``threads=1``), the plain-Python
  row's one core;
* ``fused_big_batch``: one run of B = 4096, learning steps/s (``_best_static``: the same on
  the static 10 x 7 grid: the ``best`` preset's 4096 robots, halving a cell every 100 of their
  visits, fill its one map to its 4,096-cell capacity within 400-600 steps);
* ``big_batch_floor``: what the same B = 4096 costs without the learner, on one core: the
  env's physics alone (each robot steps, and restarts when its episode ends), and the
  physics with the map lookup and the paper's action rule on the trained table (the same
  kernels, in a loop of their own here; no Q(lambda), no trigger, no records): the floor
  under ``fused_big_batch``;
* ``pipeline_b1``: one run of B = 1 stepped through the TorchRL pipeline
  (``run(fused=False)``: env step, quantizer, policy modules, learner, trigger);
* ``greedy_tests``: 32 runs x 300 starts in one kernel call;
* ``fused_runs_best_static``: the 64 runs on the ``best_static`` preset (the static 10 x 7
  grid, no splits): the same work as the plain-Python row, whose learner it is (the
  ``best`` preset's splits are not in the plain reference);
* ``cost_ratio_320_over_70``: the ``best_static`` loops with a static 320 x 7 map against
  10 x 7, seconds per step at B = 1 (64 runs) and B = 4096;
* with ``--figure6``: the Figure 6 recipe (paper preset, seeds 0-63, 400 episodes +
  100 tests each) end to end in one process, its process and recipe (``wall_seconds``)
  times; the README's first command (8 seeds, best preset) the same way; and a process
  that only imports what the recipes import, the floor under both (``--repeats`` each);
* with ``--cold``: the README's first command once with an empty JIT cache (a new
  ``NUMBA_CACHE_DIR``: compiling included, as in a fresh clone), and whether its results
  (``runs`` and ``summary``) are those of a run with the cache warm.

Timings exclude compiling: every kernel is called once first (the on-disk JIT cache
makes later processes skip it). Each rate is the best of ``--repeats`` windows.

    python benchmarks/learner.py --out results/learner.json --figure6 --cold
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import plain_python  # noqa: E402
from benchmarks._stamp import stamp  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import PRESETS, AgentConfig  # noqa: E402
from torchrl_stereonav.core import physics, statemap, tabular  # noqa: E402
from torchrl_stereonav.oracle import plan  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer, evaluate, evaluation_starts  # noqa: E402

TARGETS = {"fused_runs_seconds": 1.5, "fused_runs_steps_per_s": 2e6, "ratio_to_plain_python": 10.0,
           "fused_big_batch_steps_per_s": 5e6, "pipeline_b1_steps_per_s": 3000, "greedy_tests_seconds": 1.0,
           "cost_ratio": 1.5, "figure6_recipe_seconds": 5.0, "first_command_process_seconds": 6.0,
           "first_command_empty_cache_seconds": 25.0}  # fmt: skip


@dataclass
class Config:
    """The loop benchmark's sizes (defaults: the issue's figures)."""

    out: Path = field(default=Path("results/learner.json"), metadata={"help": "JSON output"})
    runs: int = field(default=64, metadata={"help": "runs of the fused-runs row"})
    episodes: int = field(default=400, metadata={"help": "episodes per run of the fused-runs row"})
    big_batch: int = field(default=4096, metadata={"help": "B of the big-batch row"})
    big_steps: int = field(default=200, metadata={"help": "loop steps per window of the big-batch row"})
    pipeline_steps: int = field(default=2000, metadata={"help": "steps per window of the pipeline row"})
    plain_seeds: int = field(default=4, metadata={"help": "seeds of the plain-Python row (400 episodes each)"})
    test_runs: int = field(default=32, metadata={"help": "runs of the greedy-tests row"})
    test_starts: int = field(default=300, metadata={"help": "starts of the greedy-tests row"})
    repeats: int = field(default=3, metadata={"help": "windows per figure (the best is reported)"})
    figure6: bool = field(default=False, metadata={"help": "also time the Figure 6 recipe on seeds 0-63"})
    figure6_out: Path = field(default=Path("runs/figure6_seeds_0_63"), metadata={"help": "its output directory"})
    cold: bool = field(default=False, metadata={"help": "also time the first command with an empty JIT cache"})


def preset(agent: str, n_x: int | None = None) -> AgentConfig:
    """``PRESETS[agent]``, on ``n_x`` x_left segments when given."""
    return PRESETS[agent] if n_x is None else PRESETS[agent].replace(n_x=n_x)


def fused_runs(runs: int, episodes: int, agent: str = "best", n_x: int | None = None,
               threads: int | None = None) -> tuple[float, int]:
    """Seconds and learning steps of ``runs`` seeds x ``episodes`` episodes (:func:`preset`)."""
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[runs, 1], seed=list(range(runs))), preset(agent, n_x))
    started = time.perf_counter()
    trainer.run(episodes=episodes, threads=threads)
    return time.perf_counter() - started, sum(trainer.frames)


def big_batch_rate(robots: int, steps: int, agent: str = "best", n_x: int | None = None) -> float:
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[robots], seed=0), preset(agent, n_x))
    trainer.run(frames=robots * max(steps // 10, 1))  # the first episodes
    started = time.perf_counter()
    trainer.run(frames=robots * steps)
    return robots * steps / (time.perf_counter() - started)


@numba.njit(cache=True)
def _floor_steps(params, motion, pose, target, start, steps, keys, counters, loop_steps, table, d_low, q3,
                 explore_keys, explore_counters, greedy_prob, act):  # fmt: skip
    """``loop_steps`` steps of every robot of one run: the physics, and restarts (with
    ``act``: the map lookup and the action rule choose each action; else a fixed cycle)."""
    n = pose.shape[0]
    physical = np.empty((n, 2), dtype=np.int64)
    column_values = np.empty((n, 3), dtype=np.int64)
    disparity = np.empty(n, dtype=np.float32)
    edges = np.empty((n, 5), dtype=np.float64)
    values = np.empty((n, motion.shape[0]), dtype=np.float64)
    action = np.zeros(n, dtype=np.int64)
    run, training = np.int64(0), np.bool_(True)
    total = 0.0
    for t in range(loop_steps):
        for row in range(n):
            reward, _, caught, truncated = physics.step_row(params, motion, pose, target, steps, row, action[row],
                                                            physical, column_values, disparity, edges)  # fmt: skip
            total += reward
            if caught or truncated:
                counters[run], _ = physics.reset_row(params, keys[run], counters[run], row, pose, target, start, steps)
                physics.observe_row(params, pose, target, row, physical, column_values, disparity, edges)
            if act:
                cell = statemap.lookup(table, run, physical[row, 0], physical[row, 1], d_low)
                for a in range(motion.shape[0]):
                    values[row, a] = q3[run, cell, a]
                action[row], _, explore_counters[run] = tabular.choose(values, np.int64(row), explore_keys[run],
                                                                       explore_counters[run], greedy_prob, training)  # fmt: skip
            else:
                action[row] = (t + row) % motion.shape[0]
    return total


def big_batch_floor(robots: int, steps: int) -> dict:
    """Robot-steps/s of :func:`_floor_steps` at B = ``robots``, after the best_static learner's
    first episodes (its table and the env's state): physics alone, and with the action rule."""
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[robots], seed=0), PRESETS["best_static"])
    trainer.run(frames=robots * max(steps // 10, 1))
    sim = trainer.base_env.arrays()
    head = tuple(a.copy() for a in sim)  # the floor steps its own copy of the env
    rest = (trainer.quantizer.map.arrays().table, trainer.quantizer.d_low, trainer.q.array(),
            trainer.exploration.keys.numpy().view(np.uint64), trainer.exploration.counters.numpy().copy(),
            trainer.agent.greedy_prob)  # fmt: skip
    rates = {}
    for name, act in (("physics_steps_per_s", False), ("physics_and_action_rule_steps_per_s", True)):
        _floor_steps(*head, 1, *rest, act)  # compile (or load)
        started = time.perf_counter()
        _floor_steps(*head, steps, *rest, act)
        rates[name] = robots * steps / (time.perf_counter() - started)
    return rates


def pipeline_rate(steps: int) -> float:
    trainer = OnlineTrainer(StereoNavEnv(seed=0), PRESETS["best"])
    trainer.run(frames=200, fused=False)
    started = time.perf_counter()
    trainer.run(frames=steps, fused=False)
    return steps / (time.perf_counter() - started)


def greedy_tests_seconds(runs: int, starts: int) -> float:
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[runs, 1], seed=list(range(runs))), PRESETS["best"])
    trainer.run(episodes=50)
    config = trainer.base_env.config
    given = evaluation_starts(config, starts)
    oracle = plan(config, given["start_pose"], given["target_position"]).steps
    started = time.perf_counter()
    evaluate(config, trainer.quantizer, trainer.q, given, oracle_steps=oracle)
    return time.perf_counter() - started


_IMPORTS = "torchrl_stereonav.experiment, torchrl_stereonav.cli, matplotlib.pyplot"


def process_seconds(recipe: Path | None, *args: str, env: dict | None = None) -> tuple[float, float | None]:
    """A fresh process's wall seconds running ``recipe`` (``--overwrite --no-progress``) and
    the recipe's own ``wall_seconds`` (results.json); with no recipe, only importing what
    it imports (:data:`_IMPORTS`), the floor under every recipe's process time. ``env``:
    the process's environment (default: this one's)."""
    command = [sys.executable, str(recipe), *args, "--overwrite", "--no-progress"] if recipe is not None else \
        [sys.executable, "-c", f"import {_IMPORTS}"]  # fmt: skip
    started = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, env=env)
    seconds = time.perf_counter() - started
    if recipe is None:
        return seconds, None
    out = Path(args[args.index("--out") + 1])
    return seconds, json.loads((out / "results.json").read_text())["wall_seconds"]


def cold_first_command(recipe: Path, out: Path) -> dict:
    """The README's first command from an empty JIT cache (a new ``NUMBA_CACHE_DIR``, as in a
    fresh clone) and again with the cache it filled: both process times, and whether the
    two give the same ``runs`` and ``summary`` (compiling must change no result)."""
    with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold, _ = process_seconds(recipe, "--out", str(out / "cold"), env=env)
        warm, _ = process_seconds(recipe, "--out", str(out / "warm"), env=env)
    results = [json.loads((out / name / "results.json").read_text()) for name in ("cold", "warm")]
    same = all(results[0][key] == results[1][key] for key in ("runs", "summary"))
    return {"seeds": "0-7", "preset": "best", "process_seconds": cold, "warm_process_seconds": warm,
            "same_results_as_warm": same}


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    best = lambda f: min(f() for _ in range(args.repeats))  # noqa: E731
    # Compile (or load) every kernel first.
    fused_runs(2, 2), big_batch_rate(8, 2), big_batch_floor(8, 2), pipeline_rate(10), greedy_tests_seconds(2, 4)
    plain_steps, plain = 0, 0.0
    for _ in range(args.repeats):  # best of the windows, as for every other row
        started = time.perf_counter()
        plain_steps = sum(plain_python.train(seed) for seed in range(args.plain_seeds))
        plain = max(plain, plain_steps / (time.perf_counter() - started))
    timings = [fused_runs(args.runs, args.episodes) for _ in range(args.repeats)]
    seconds, steps = min(timings)
    one_thread = min(fused_runs(args.runs, args.episodes, threads=1)[0] for _ in range(args.repeats))
    # The cost ratio compares two static maps: the best_static preset (it never splits) on 320 and 10 segments.
    static = [min(fused_runs(args.runs, args.episodes, "best_static", n_x) for _ in range(args.repeats))
              for n_x in (10, 320)]  # fmt: skip
    big = max(big_batch_rate(args.big_batch, args.big_steps) for _ in range(args.repeats))
    floors = [big_batch_floor(args.big_batch, args.big_steps) for _ in range(args.repeats)]
    big_static = [max(big_batch_rate(args.big_batch, args.big_steps, "best_static", n_x) for _ in range(args.repeats))
                  for n_x in (10, 320)]  # fmt: skip
    result = {
        "machine": "this 2-core CPU, one process",
        "targets": TARGETS,
        "plain_python": {"seeds": args.plain_seeds, "episodes": 400, "steps": plain_steps, "steps_per_s": plain},
        "fused_runs": {"runs": args.runs, "episodes": args.episodes, "preset": "best", "seconds": seconds,
                       "steps": steps, "steps_per_s": steps / seconds, "ratio_to_plain_python": steps / seconds / plain,
                       "threads": len(os.sched_getaffinity(0))},
        "fused_runs_one_thread": {"seconds": one_thread, "steps_per_s": steps / one_thread,
                                  "ratio_to_plain_python": steps / one_thread / plain},
        "fused_big_batch": {"robots": args.big_batch, "steps_per_s": big},
        "fused_big_batch_best_static": {"robots": args.big_batch, "steps_per_s": big_static[0]},
        "big_batch_floor": {"robots": args.big_batch, "threads": 1, **{k: max(f[k] for f in floors) for k in floors[0]}},
        "pipeline_b1": {"steps_per_s": max(pipeline_rate(args.pipeline_steps) for _ in range(args.repeats))},
        "greedy_tests": {"runs": args.test_runs, "starts": args.test_starts,
                         "seconds": best(lambda: greedy_tests_seconds(args.test_runs, args.test_starts))},
        "fused_runs_best_static": {"seconds": static[0][0], "steps": static[0][1],
                                   "steps_per_s": static[0][1] / static[0][0],
                                   "ratio_to_plain_python": static[0][1] / static[0][0] / plain},
        "cost_ratio_320_over_70": {"preset": "best_static",
                                   "runs_b1": (static[1][0] / static[1][1]) / (static[0][0] / static[0][1]),
                                   "big_batch": big_static[0] / big_static[1]},
    }  # fmt: skip
    if args.figure6:
        recipe = Path(__file__).resolve().parent.parent / "recipes" / "state_map.py"
        figure6 = [process_seconds(recipe, "--preset", "paper", "--seeds", "0-63", "--out", str(args.figure6_out))
                   for _ in range(args.repeats)]  # fmt: skip
        first = [process_seconds(recipe, "--out", str(args.figure6_out.with_name("first_command")))
                 for _ in range(args.repeats)]  # fmt: skip
        imports = [process_seconds(None) for _ in range(args.repeats)]
        result["figure6"] = {"seeds": "0-63", "preset": "paper", "process_seconds": [p for p, _ in figure6],
                             "recipe_seconds": [r for _, r in figure6]}  # fmt: skip
        result["first_command"] = {"seeds": "0-7", "preset": "best", "process_seconds": [p for p, _ in first],
                                   "recipe_seconds": [r for _, r in first]}  # fmt: skip
        result["imports_only"] = {"modules": _IMPORTS, "process_seconds": [p for p, _ in imports]}
    if args.cold:
        recipe = Path(__file__).resolve().parent.parent / "recipes" / "state_map.py"
        result["first_command_empty_cache"] = cold_first_command(recipe, args.figure6_out.with_name("first_command"))
    result["stamp"] = stamp()
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
