"""How short can the greedy paths of the static 10 x 7 cells be? A local search over cell policies.

A diagnostic for the 1.25x target of the reproduction work (what limits it), not a
paper figure. A deterministic cell policy gives each of the map's cells one action;
the greedy policy of a learnt table is one. Starting from the greedy policies that
the best_static preset learns in ``--episodes`` episodes (one per seed of ``--seeds``, the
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

With ``--split-mixed true`` the seeds learn with ``--agent.split_mixed`` instead, and each
seed's search and tests run on the map it has learnt (its cells, splits included).

    python benchmarks/cell_policy_search.py --out results/cell_policy_search.json
    python benchmarks/cell_policy_search.py --split-mixed true --episodes 800 --seeds 0-2 --sweeps 2 --out results/cell_policy_search_split_mixed.json
"""

from __future__ import annotations

import functools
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
from torchrl_stereonav.stats import figure_ci  # noqa: E402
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
    split_mixed: bool = field(default=False, metadata={"help": "learn with --agent.split_mixed: search each "
                                                                "seed's learnt map instead of the static one"})

    def __post_init__(self) -> None:
        for name in ("episodes", "search_starts", "sweeps"):
            check_int(name, getattr(self, name), 1)
        check_seed("search_seed", self.search_seed)
        if self.cells is not None:
            check_int("cells", self.cells, 1)


def replicated(quantizer: HybridStateQuantizer, run: int, copies: int) -> HybridStateQuantizer:
    """A quantizer of ``copies`` runs, each holding run ``run``'s map of ``quantizer``."""
    source = quantizer.map
    copy = HybridStateQuantizer(source.n_x, source.n_d, runs=copies, max_cells=source.max_cells)
    copy.map.load_state_dict({k: v[run].expand(copies, *v.shape[1:]).clone() for k, v in source.state_dict().items()})
    return copy


def policy_tests(config, policies: torch.Tensor, starts, oracle, maps=None) -> list[dict]:
    """Greedy tests of deterministic cell policies ``[P, cells]`` (one action per cell), every
    policy a run of one batched test, on the static 10 x 7 map or on ``maps(P)``'s (a
    quantizer of P runs, e.g. :func:`replicated`)."""
    runs, cells = policies.shape
    quantizer = HybridStateQuantizer(10, 7, runs=runs) if maps is None else maps(runs)
    table = TabularQ(quantizer.map.max_cells, config.num_actions, runs=runs)
    with torch.no_grad():
        table.table.zero_()
        table.table[:, :cells].scatter_(-1, policies.unsqueeze(-1), 1.0)  # the policy's action is the one best
    return evaluate(config, quantizer, table, starts, oracle_steps=oracle)


def search(config, start: torch.Tensor, starts, oracle, sweeps: int, cells: int,
           maps=None) -> tuple[torch.Tensor, list[float]]:  # fmt: skip
    """Coordinate ascent from ``start`` ``[n]`` over its first ``cells`` cells; returns the
    policy and the search set's mean steps before the first and after every sweep."""
    policy = start.clone()
    num_actions = config.num_actions
    history = [policy_tests(config, policy.unsqueeze(0), starts, oracle, maps)[0]["mean_steps"]]
    for _ in range(sweeps):
        changed = False
        for cell in range(cells):
            candidates = policy.unsqueeze(0).repeat(num_actions, 1)
            candidates[:, cell] = torch.arange(num_actions)
            steps = torch.tensor([t["mean_steps"] for t in policy_tests(config, candidates, starts, oracle, maps)],
                                 dtype=torch.float64)
            best = int(steps.argmin())  # the first of equals: the lowest action
            if steps[best] < steps[int(policy[cell])]:
                policy[cell], changed = best, True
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
    agent = PRESETS["best_static"].replace(split_mixed=args.split_mixed)
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[len(seeds), 1], seed=list(seeds)), agent)
    trainer.run(episodes=args.episodes)
    counts = trainer.quantizer.map.num_cells
    if not args.split_mixed and counts != [70] * len(seeds):
        raise SystemExit("cell_policy_search.py: error: the best_static preset split a cell; the search needs the static map")
    search_starts = evaluation_starts(config, args.search_starts, args.search_seed)
    search_oracle = plan(config, search_starts["start_pose"], search_starts["target_position"]).steps
    test_sets = {}
    for name, seed in TEST_SETS.items():
        starts = evaluation_starts(config, 100, seed)
        test_sets[name] = (starts, plan(config, starts["start_pose"], starts["target_position"]).steps)
    runs = []
    for row, seed in enumerate(seeds):
        # The seed's own map (the static grid, or what split_mixed learnt), built once per size.
        maps = functools.lru_cache(maxsize=None)(functools.partial(replicated, trainer.quantizer, row))
        learnt = trainer.q.table.detach()[row, : counts[row]].argmax(-1)  # the greedy actions (first of ties)
        cells = counts[row] if args.cells is None else min(args.cells, counts[row])
        found, history = search(config, learnt, search_starts, search_oracle, args.sweeps, cells, maps)
        tests = {}
        for name, (starts, oracle) in test_sets.items():  # both policies in one batched test
            both = policy_tests(config, torch.stack((learnt, found)), starts, oracle, maps)
            for label, test in zip(("learnt", "searched"), both):
                tests[f"{name}_{label}"] = {k: test[k] for k in FIGURES}
        runs.append({"seed": seed, "cells": counts[row], "searched_cells": cells, "search_mean_steps": history,
                     "changed_cells": int((found != learnt).sum()), "policy": found.tolist(), **tests})  # fmt: skip
    summary = {f"{name}_{label}": {k: figure_ci(k, (r[f"{name}_{label}"][k] for r in runs)) for k in FIGURES}
               for name in TEST_SETS for label in ("learnt", "searched")}  # fmt: skip
    result = {"benchmark": "cell_policy_search", "seeds": list(seeds), "episodes": args.episodes,
              "split_mixed": args.split_mixed,
              "search": {"starts": args.search_starts, "seed": args.search_seed, "sweeps": args.sweeps, "cells": args.cells,
                         "oracle_mean_steps": float(search_oracle.double().mean())},
              "runs": runs, "summary": summary, "wall_seconds": time.perf_counter() - started}  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
