"""How well can a map's cells act at all? Two fixed policies per map.

A diagnostic for the reproduction work (what limits the learner), not a paper
figure. Poses are collected along oracle episodes and random-policy episodes
from random starts; from each, every action is simulated once. For a map:

* ``oracle vote``: each cell takes the action the privileged oracle chose most
  often in its states (ties: the lowest action);
* ``value iteration``: Q iteration (gamma 0.9) on the sampled transitions with
  the cells as states, i.e. what tabular Q-learning converges to on these cells
  when every state-action pair is sampled this way (lambda = 0, averaging
  step sizes), without exploration noise or trace effects.

Each policy is tested greedily from the same 100 starts as the learner. Maps:
the paper's static grids (3, 10 and 320 x-segments by 7 d' regions), 20 x 7, the map the
Figure 6 learner ends with (seed 0), and the full physical grid (one cell per
``(x_left, d')``), the finest state the paper's features give.

    python benchmarks/cell_policy_bound.py --out results/cell_policy_bound.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torchrl_stereonav.cli import write_json  # noqa: E402
from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.oracle import OraclePolicy, plan  # noqa: E402
from torchrl_stereonav.tabular import TabularQ  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer, evaluate, evaluation_starts  # noqa: E402
from torchrl_stereonav.transforms import HybridStateQuantizer  # noqa: E402


def visits(robots: int, seed: int, choose, max_steps: int = 60) -> dict[str, torch.Tensor]:
    """``physical_state``, ``action``, ``pose`` and ``target_position`` of every step that
    robots take from random starts until their episodes end; ``choose(td)`` writes the action."""
    env = StereoNavEnv(batch_size=[robots], seed=seed, privileged_observations=True)
    td = env.reset()
    keys = ("physical_state", "action", "pose", "target_position")
    seen = {key: [] for key in keys}
    active = torch.ones(robots, dtype=torch.bool)
    for _ in range(max_steps):
        choose(td)
        for key in keys:
            seen[key].append(td[key][active])
        td = env.step(td)
        active = active & ~td["next", "done"].reshape(-1)
        if not bool(active.any()):
            break
        td = env.step_mdp(td)
    return {key: torch.cat(values) for key, values in seen.items()}


def oracle_visits(robots: int, seed: int) -> dict[str, torch.Tensor]:
    """:func:`visits` along oracle episodes."""
    return visits(robots, seed, OraclePolicy(StereoNavEnv().config))


def random_visits(robots: int, seed: int) -> dict[str, torch.Tensor]:
    """:func:`visits` of uniformly random actions."""
    generator = torch.Generator().manual_seed(seed)
    num_actions = StereoNavEnv().config.num_actions

    def choose(td):
        td["action"] = torch.randint(0, num_actions, td.batch_size, generator=generator)

    return visits(robots, seed, choose)


def every_action(poses: torch.Tensor, targets: torch.Tensor) -> dict[str, torch.Tensor]:
    """The physical state of each pose and, per action, the next one, reward and termination."""
    env = StereoNavEnv(batch_size=[poses.shape[0]], seed=0)
    given = TensorDict({"start_pose": poses, "target_position": targets}, [poses.shape[0]])
    state = env.reset(given.clone(), set_state=True)["physical_state"]
    nxt, reward, terminated = [], [], []
    for action in range(env.config.num_actions):
        td = env.reset(given.clone(), set_state=True)
        td["action"] = torch.full((poses.shape[0],), action)
        out = env.step(td)["next"]
        nxt.append(out["physical_state"])
        reward.append(out["reward"].reshape(-1).double())
        terminated.append(out["terminated"].reshape(-1))
    return {"state": state, "next": torch.stack(nxt), "reward": torch.stack(reward),
            "terminated": torch.stack(terminated)}  # fmt: skip


def iterated_policy(quantizer: HybridStateQuantizer, samples: dict[str, torch.Tensor], gamma: float = 0.9,
                    sweeps: int = 300) -> TabularQ:  # fmt: skip
    """Q iteration on the sampled transitions, the map's cells as states."""
    cells = quantizer.lookup(samples["state"])  # [N]
    num_actions, n = samples["next"].shape[:2]
    next_cells = quantizer.lookup(samples["next"])  # [A, N]
    slot = (cells * num_actions).unsqueeze(0) + torch.arange(num_actions).unsqueeze(1)  # [A, N]
    size = quantizer.num_cells * num_actions
    counts = torch.zeros(size, dtype=torch.float64).index_add_(0, slot.reshape(-1), torch.ones(slot.numel(),
                                                                dtype=torch.float64))  # fmt: skip
    sampled = counts > 0
    q = torch.zeros(size, dtype=torch.float64)
    keep = ~samples["terminated"]
    for _ in range(sweeps):
        best = torch.where(sampled, q, -torch.inf).reshape(-1, num_actions).amax(1)
        best = torch.where(torch.isinf(best), 0.0, best)  # a cell never sampled: no future
        target = samples["reward"] + gamma * best[next_cells] * keep
        total = torch.zeros(size, dtype=torch.float64).index_add_(0, slot.reshape(-1), target.reshape(-1))
        q = torch.where(sampled, total / counts.clamp_min(1), q)
    table = TabularQ(quantizer.num_cells, num_actions)
    table.table.copy_(torch.where(sampled, q, -1e9).reshape(-1, num_actions))
    return table


def voted_policy(quantizer: HybridStateQuantizer, states: torch.Tensor, actions: torch.Tensor,
                 num_actions: int) -> tuple[TabularQ, float]:  # fmt: skip
    """A table whose greedy action is each cell's most frequent oracle action; and the
    fraction of visits that agree with their cell's vote (1.0: no aliasing on these visits)."""
    cells = quantizer.lookup(states)
    votes = torch.zeros(quantizer.num_cells, num_actions, dtype=torch.float64)
    votes.index_put_((cells, actions), torch.ones(cells.numel(), dtype=torch.float64), accumulate=True)
    choice = votes.argmax(dim=1)  # ties and unvisited cells: the lowest action
    table = TabularQ(quantizer.num_cells, num_actions)
    table.table[torch.arange(quantizer.num_cells), choice] = 1.0
    agreement = float((choice[cells] == actions).double().mean())
    return table, agreement


def full_grid() -> HybridStateQuantizer:
    """One cell per physical state (320 x 160)."""
    edges = list(range(-31, 128))
    return HybridStateQuantizer(320, len(edges) + 1, d_edges=edges, max_cells=320 * 160)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--robots", type=int, default=2000, help="oracle episodes that vote")
    parser.add_argument("--episodes", type=int, default=400, help="Figure 6 learning episodes")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    config = StereoNavEnv().config
    starts = evaluation_starts(config, 100, 2024)
    oracle = plan(config, starts["start_pose"], starts["target_position"]).steps
    led, wandered = oracle_visits(args.robots, seed=7), random_visits(args.robots // 4, seed=8)
    states, actions = led["physical_state"], led["action"]
    samples = every_action(torch.cat((led["pose"], wandered["pose"])),
                           torch.cat((led["target_position"], wandered["target_position"])))  # fmt: skip
    learner = OnlineTrainer(StereoNavEnv(seed=0))
    learner.run(episodes=args.episodes)
    maps = {
        "static 3 x 7": HybridStateQuantizer(3, 7),
        "static 10 x 7 (paper)": HybridStateQuantizer(10, 7),
        "static 20 x 7": HybridStateQuantizer(20, 7),
        "static 320 x 7": HybridStateQuantizer(320, 7),
        f"Figure 6 learnt map, seed 0 ({learner.quantizer.num_cells} cells)": learner.quantizer,
        "full physical grid (320 x 160)": full_grid(),
    }
    rows = []
    for name, quantizer in maps.items():
        voted, agreement = voted_policy(quantizer, states, actions, config.num_actions)
        row = {"map": name, "cells": quantizer.num_cells,
               "cells_visited_by_oracle": int(quantizer.lookup(states).unique().numel()),
               "vote_agreement": agreement}  # fmt: skip
        for label, table in (("oracle_vote", voted), ("value_iteration", iterated_policy(quantizer, samples))):
            result = evaluate(config, quantizer, table, starts, oracle_steps=oracle)
            row[label] = {"success_rate": result["success_rate"], "mean_steps": result["mean_steps"],
                          "steps_ratio_to_oracle": result["steps_ratio_to_oracle"]}  # fmt: skip
        rows.append(row)
    learnt = evaluate(config, learner.quantizer, learner.q, starts, oracle_steps=oracle)
    result = {
        "benchmark": "cell_policy_bound",
        "oracle_visits": int(states.shape[0]),
        "sampled_poses": int(samples["state"].shape[0]),
        "oracle_mean_steps": float(oracle.double().mean()),
        "rows": rows,
        "figure6_learnt_values_on_the_same_map": {
            "success_rate": learnt["success_rate"], "mean_steps": learnt["mean_steps"],
        },
        "seconds": time.perf_counter() - start,
    }  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
