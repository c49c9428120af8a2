"""Sweeps: the same per-seed rows on every engine and chunking, resumable, clear refusals."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from helpers import interrupt_at, run_recipe
from torchrl_stereonav import sweep

VARIANTS = {"paper": {}, "lam0": {"agent.lam": 0, "agent.alpha_visits": 10}, "no_loops": {"agent.loop_window": None}}
# The paper preset is every variant's base (state_map's own default is the best preset).
COMMON = ["--common", "preset=paper", "episodes=4", "eval.starts=3", "env.max_episode_steps=40"]


def variants_file(folder: Path, variants=VARIANTS) -> Path:
    path = folder / "variants.json"
    path.write_text(json.dumps(variants))
    return path


def rows(out: Path) -> list[dict]:
    return json.loads((out / "rows.json").read_text())["rows"]


def run_sweep(out: Path, variants: Path, *extra: str) -> None:
    run_recipe("sweep.py", "--variants", str(variants), "--seeds", "0-2", *COMMON, "--out", str(out),
               "--no-progress", *extra)  # fmt: skip


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> Path:
    """The in-process sweep of :data:`VARIANTS` on seeds 0-2 (read by several tests, run once)."""
    folder = tmp_path_factory.mktemp("whole")
    run_sweep(folder / "sweep", variants_file(folder))
    return folder / "sweep"


def test_engines_and_chunks_give_the_same_rows(tmp_path, whole):
    pytest.importorskip("ray")
    file = variants_file(tmp_path)
    run_sweep(tmp_path / "ray", file, "--engine", "ray", "--num-cpus", "1", "--chunk", "2")
    first, second = rows(whole), rows(tmp_path / "ray")
    assert first == second and len(first) == 9
    assert [(r["variant"], r["seed"]) for r in first] == [(v, s) for v in VARIANTS for s in (0, 1, 2)]
    # Each row is the recipe's own row for that seed, run alone.
    alone = tmp_path / "alone"
    run_recipe("state_map.py", "--seeds", "1", "--episodes", "4", "--eval.starts", "3", "--env.max_episode_steps", "40",
               "--preset", "paper", "--agent.lam", "0", "--agent.alpha_visits", "10", "--out", str(alone),
               "--no-progress")  # fmt: skip
    (mine,) = json.loads((alone / "results.json").read_text())["runs"]
    assert {k: v for k, v in first[4].items() if k != "variant"} == sweep._scalars(mine)
    summary = json.loads((tmp_path / "ray" / "summary.json").read_text())["summary"]
    lam0 = [r for r in first if r["variant"] == "lam0"]
    assert summary[1]["variant"] == "lam0" and summary[1]["seeds"] == 3
    assert summary[1]["eval_success_rate"] == pytest.approx(sum(r["eval_success_rate"] for r in lam0) / 3)
    assert (tmp_path / "ray" / "rows.csv").read_text().count("\n") == 10
    assert (tmp_path / "ray" / "summary.csv").read_text().count("\n") == 4
    assert (tmp_path / "ray" / "sweep.png").stat().st_size > 5000
    cells = json.loads((tmp_path / "ray" / "sweep.json").read_text())["cells"]
    assert len(cells) == 6 and all(c["seconds"] > 0 for c in cells)


def test_an_interrupted_sweep_resumes_without_rerunning_finished_cells(tmp_path, monkeypatch, whole):
    file = variants_file(tmp_path)
    out = tmp_path / "cut"
    interrupt_at(monkeypatch, 230)  # in the second variant's cell (the first takes 160 steps)
    with pytest.raises(SystemExit) as stopped:
        run_sweep(out, file)
    monkeypatch.undo()
    assert stopped.value.code == 130
    status = json.loads((out / "status.json").read_text())
    assert status == {"complete": False, "interrupted": True}
    first = out / "cells" / "paper" / "seeds_0-2"
    assert json.loads((first / "status.json").read_text())["complete"]
    assert (out / "cells" / "lam0" / "seeds_0-2" / "resume.pt").exists()
    stamp = (first / "results.json").stat().st_mtime_ns
    run_sweep(out, file, "--resume")
    assert (first / "results.json").stat().st_mtime_ns == stamp  # read back, not rerun
    assert rows(out) == rows(whole)


def test_a_figure_7_sweep_has_a_row_per_seed_with_its_test_points(tmp_path):
    file = variants_file(tmp_path, {"paper": {}, "coarse": {"segments": [3]}})
    run_recipe("sweep.py", "--recipe", "initial_resolution", "--variants", str(file), "--seeds", "0-1",
               "--common", "preset=paper", "segments=[10]", "episodes=[1,3]", "eval.starts=3", "--out", str(tmp_path / "f7"),
               "--no-progress")  # fmt: skip
    table = rows(tmp_path / "f7")
    assert [(r["variant"], r["seed"]) for r in table] == [("paper", 0), ("paper", 1), ("coarse", 0), ("coarse", 1)]
    assert "success_rate@10x3" in table[0] and "success_rate@3x3" in table[2]
    assert table[0]["new_cells@10x1"] <= table[0]["new_cells@10x3"]


@pytest.mark.parametrize(
    "variants, args, message",
    [
        ({"bad": {"agent.alpha": 2}}, [], "variant 'bad'"),
        ({"bad": {"agent.no_such_field": 1}}, [], "variant 'bad'"),
        ([1, 2], [], "must map variant names"),
        ({"a/b": {}}, [], "plain folder name"),
        (VARIANTS, ["--recipe", "nonexistent"], "recipe must name"),
        (VARIANTS, ["--engine", "dask"], "engine must be one of"),
        (VARIANTS, ["--common", "episodes"], "key=value"),
    ],
)
def test_bad_sweeps_are_refused_before_anything_runs(tmp_path, capsys, variants, args, message):
    out = tmp_path / "sweep"
    with pytest.raises(SystemExit) as error:
        run_recipe("sweep.py", "--variants", str(variants_file(tmp_path, variants)), "--out", str(out), *args)
    text = f"{error.value.code} {capsys.readouterr().err}"
    assert message in text, text
    assert not out.exists()


def test_without_ray_the_ray_engine_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    with pytest.raises(ImportError, match=r'pip install -e "\.\[ray\]"'):
        sweep.RayEngine()
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: None if name == "ray" else object())
    with pytest.raises(SystemExit):
        run_recipe("sweep.py", "--variants", str(variants_file(tmp_path)), "--engine", "ray", "--out",
                   str(tmp_path / "s"))  # fmt: skip
    assert "pip install" in capsys.readouterr().err
