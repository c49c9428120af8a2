"""How short can the greedy paths of the static 10 x 7 cells be? A local search over cell policies.

A diagnostic for the 1.25x target of the reproduction work (what limits it), not a
paper figure. A deterministic cell policy gives each of the map's cells one action;
the greedy policy of a learnt table is one. Starting from the greedy policies that
the best preset learns in ``--episodes`` episodes (one per seed of ``--seeds``, the
seeds trained as one batch), coordinate ascent changes one cell at a time: for every
cell in turn, all its actions are tried (one batched greedy test of every candidate
policy, the candidates as runs) and the one with the fewest mean steps is kept, a
failed test counting at the step cap, as everywhere. Sweeps over all cells repeat
until none changes or ``--sweeps`` have run.

The search is scored on its own start set (``--search-starts`` starts of
``--search-seed``, 99 by default: neither the validation set, seed 7, nor the test set,
seed 2024). The start and searched policies are then tested on the validation and test
sets (100 starts each). Coordinate ascent finds a local optimum, so the figure is what
some 10 x 7 cell policy reaches, not a bound on all of them.

    python benchmarks/cell_policy_search.py --out results/cell_policy_search.json
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from torchrl_stereonav import StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import parse_config, parse_seeds, write_json  # noqa: E402
from torchrl_stereonav.config import PRESETS, check_int, check_seed  # noqa: E402
from torchrl_stereonav.oracle import plan  # noqa: E402
from torchrl_stereonav.stats import mean_ci  # noqa: E402
from torchrl_stereonav.tabular import TabularQ  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer, evaluate, evaluation_starts  # noqa: E402
from torchrl_stereonav.transforms import HybridStateQuantizer  # noqa: E402

FIGURES = ("success_rate", "steps_ratio_to_oracle", "spl")
TEST_SETS = {"validation": 7, "test": 2024}


@dataclass
class Config:
    """The cell-policy search (each field is a command-line option)."""

    out: Path = field(default=Path("results/cell_policy_search.json"), metadata={"help": "JSON output"})
    seeds: str = field(default="0-4", metadata={"help": "seeds whose learnt policies start a search each"})
    episodes: int = field(default=400, metadata={"help": "learning episodes of the start policies"})
    search_starts: int = field(default=300, metadata={"help": "starts that score the search"})
    search_seed: int = field(default=99, metadata={"help": "seed of the search's start set"})
    sweeps: int = field(default=3, metadata={"help": "most sweeps over the cells"})
    cells: int | None = field(default=None, metadata={"help": "search the first N cells only (default: all)"})

    def __post_init__(self) -> None:
        for name in ("episodes", "search_starts", "sweeps"):
            check_int(name, getattr(self, name), 1)
        check_seed("search_seed", self.search_seed)
        if self.cells is not None:
            check_int("cells", self.cells, 1)


def policy_tests(config, policies: torch.Tensor, starts, oracle) -> list[dict]:
    """Greedy tests of deterministic cell policies ``[P, cells]`` (one action per cell) on the
    static 10 x 7 map, every policy a run of one batched test."""
    runs, cells = policies.shape
    table = TabularQ(cells, config.num_actions, runs=runs)
    with torch.no_grad():
        table.table.zero_()
        table.table.scatter_(-1, policies.unsqueeze(-1), 1.0)  # the policy's action is the one best
    return evaluate(config, HybridStateQuantizer(10, 7, runs=runs), table, starts, oracle_steps=oracle)


def search(config, start: torch.Tensor, starts, oracle, sweeps: int, cells: int) -> tuple[torch.Tensor, list[float]]:
    """Coordinate ascent from ``start`` ``[cells]``; returns the policy and the search set's
    mean steps before the first and after every sweep."""
    policy = start.clone()
    num_actions = config.num_actions
    history = [policy_tests(config, policy.unsqueeze(0), starts, oracle)[0]["mean_steps"]]
    for _ in range(sweeps):
        changed = False
        for cell in range(cells):
            candidates = policy.unsqueeze(0).repeat(num_actions, 1)
            candidates[:, cell] = torch.arange(num_actions)
            steps = torch.tensor([t["mean_steps"] for t in policy_tests(config, candidates, starts, oracle)],
                                 dtype=torch.float64)
            best = int(steps.argmin())  # the first of equals: the lowest action
            if steps[best] < steps[int(policy[cell])]:
                policy[cell], changed = best, True
                current = float(steps[best])
            else:
                current = float(steps[int(policy[cell])])
        history.append(current)
        if not changed:
            break
    return policy, history


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    seeds = parse_seeds(args.seeds)
    started = time.perf_counter()
    config = StereoNavEnv().config
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[len(seeds), 1], seed=list(seeds)), PRESETS["best"])
    trainer.run(episodes=args.episodes)
    if trainer.quantizer.map.num_cells != [70] * len(seeds):
        raise SystemExit("cell_policy_search.py: error: the best preset split a cell; the search needs the static map")
    cells = 70 if args.cells is None else min(args.cells, 70)
    learnt = trainer.q.table.detach()[:, :70].argmax(-1)  # [seeds, 70]: the greedy actions (first of ties)
    search_starts = evaluation_starts(config, args.search_starts, args.search_seed)
    search_oracle = plan(config, search_starts["start_pose"], search_starts["target_position"]).steps
    found, histories = [], []
    for row in range(len(seeds)):
        policy, history = search(config, learnt[row], search_starts, search_oracle, args.sweeps, cells)
        found.append(policy)
        histories.append(history)
    found = torch.stack(found)
    sets = {}
    for name, seed in TEST_SETS.items():
        starts = evaluation_starts(config, 100, seed)
        oracle = plan(config, starts["start_pose"], starts["target_position"]).steps
        sets[name] = {label: policy_tests(config, policies, starts, oracle)
                      for label, policies in (("learnt", learnt), ("searched", found))}  # fmt: skip
    runs = []
    for row, seed in enumerate(seeds):
        runs.append({"seed": seed, "search_mean_steps": histories[row], "changed_cells": int((found[row] != learnt[row]).sum()),
                     "policy": found[row].tolist(),
                     **{f"{name}_{label}": {k: tests[row][k] for k in FIGURES}
                        for name, by_label in sets.items() for label, tests in by_label.items()}})  # fmt: skip
    summary = {f"{name}_{label}": {k: mean_ci(r[f"{name}_{label}"][k] for r in runs) for k in FIGURES}
               for name in TEST_SETS for label in ("learnt", "searched")}  # fmt: skip
    result = {"benchmark": "cell_policy_search", "seeds": list(seeds), "episodes": args.episodes,
              "search": {"starts": args.search_starts, "seed": args.search_seed, "sweeps": args.sweeps, "cells": cells,
                         "oracle_mean_steps": float(search_oracle.double().mean())},
              "runs": runs, "summary": summary, "wall_seconds": time.perf_counter() - started}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
