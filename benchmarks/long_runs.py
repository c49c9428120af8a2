"""The main job for longer: training time and peak memory against the number of episodes.

Runs ``recipes/state_map.py --seeds 0-63 --episodes N --no-figures --no-progress`` in a
fresh process for each N (default 10, 2,000 and 16,000) and reads the run's
``train_seconds`` (results.json) and the process's peak resident memory
(``ru_maxrss``, imports included). ``growth_mib`` is each peak minus the first N's, the
memory the longer run itself costs; ``time_vs_base`` each training time over that of
``--base`` episodes (default 2,000). Each tree first runs one episode unrecorded, so
that compiling its kernels (a tree of its own has a JIT cache of its own) lands in no
row. With ``--reference DIR`` (a checkout of another
commit, e.g. ``git worktree add /tmp/ref <commit>``) the same runs go through that
tree too, interleaved with this one's, so both sets of rows come from one run.

    python benchmarks/long_runs.py --out results/long_runs.json
    python benchmarks/long_runs.py --reference /tmp/ref --out results/long_runs.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks._stamp import ROOT, stamp  # noqa: E402
from torchrl_stereonav.cli import write_json  # noqa: E402

_CHILD = """
import json, resource, sys
from torchrl_stereonav.sweep import run_script
run_script(sys.argv[1], sys.argv[2:])
print(json.dumps({"peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def one_run(tree: Path, episodes: int, seeds: str) -> dict:
    """The main job of ``tree`` for ``episodes`` episodes, in a fresh process."""
    with tempfile.TemporaryDirectory() as out:
        args = ["--seeds", seeds, "--episodes", str(episodes), "--no-figures", "--no-progress", "--out", out, "--overwrite"]
        env = dict(os.environ, PYTHONPATH=str(tree))
        done = subprocess.run([sys.executable, "-c", _CHILD, str(tree / "recipes" / "state_map.py"), *args],
                              cwd=tree, env=env, capture_output=True, text=True, check=True)  # fmt: skip
        peak = json.loads(done.stdout.strip().splitlines()[-1])["peak_rss_mib"]
        results = json.loads((Path(out) / "results.json").read_text())
    return {"episodes": episodes, "train_seconds": results["train_seconds"], "peak_rss_mib": peak,
            "eval_success_rate": results["summary"]["eval_success_rate"]["mean"]}  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--episodes", type=int, nargs="+", default=[10, 2000, 16000])
    parser.add_argument("--seeds", default="0-63")
    parser.add_argument("--base", type=int, default=2000, help="the episodes the times are compared with")
    parser.add_argument("--reference", type=Path, default=None, help="a checkout of the tree to compare with")
    args = parser.parse_args(argv)
    if any(n < 1 for n in args.episodes):
        parser.error(f"--episodes must be ints >= 1, got {args.episodes}")
    if args.base not in args.episodes:
        parser.error(f"--base must be one of --episodes {args.episodes}, got {args.base}")
    if args.reference is not None and not (args.reference / "recipes" / "state_map.py").is_file():
        parser.error(f"--reference must be a checkout holding recipes/state_map.py, got {args.reference}")
    trees = {"this": ROOT} | ({"reference": args.reference.resolve()} if args.reference is not None else {})
    rows: dict[str, list[dict]] = {name: [] for name in trees}
    for tree in trees.values():
        one_run(tree, 1, args.seeds)  # the JIT cache filled
    for episodes in args.episodes:  # interleaved: the machine's load falls on both alike
        for name, tree in trees.items():
            rows[name].append(one_run(tree, episodes, args.seeds))
    for name, mine in rows.items():
        first, base = mine[0], mine[args.episodes.index(args.base)]
        for row in mine:
            row["growth_mib"] = row["peak_rss_mib"] - first["peak_rss_mib"]
            row["time_vs_base"] = row["train_seconds"] / base["train_seconds"]
    result = {"benchmark": "long_runs", "seeds": args.seeds, "base_episodes": args.base, "stamp": stamp(), "rows": rows}
    if args.reference is not None:
        result["reference_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=args.reference,
                                                    capture_output=True, text=True).stdout.strip() or None  # fmt: skip
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
