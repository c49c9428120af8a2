"""Smoke runs of the benchmark scripts with tiny budgets: they run and write their JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks import env_throughput, learner


def test_env_throughput_writes_its_table(tmp_path: Path):
    out = tmp_path / "env.json"
    env_throughput.main(["--out", str(out), "--batch-sizes", "1", "8", "--pixel-batch-sizes", "2",
                         "--seconds", "0.05", "--repeats", "1"])  # fmt: skip
    result = json.loads(out.read_text())
    assert [(r["batch_size"], r["pixels"]) for r in result["rows"]] == [(1, False), (8, False), (2, True)]
    for row in result["rows"]:
        assert row["torchrl_env_steps_per_s"] > 0 and row["numpy_reference_steps_per_s"] > 0
        assert row["ratio_torchrl_over_numpy"] == pytest.approx(
            row["torchrl_env_steps_per_s"] / row["numpy_reference_steps_per_s"]
        )
    floor = result["b1_framework_floor"]["step"]
    assert floor["ratio_to_floor"] == pytest.approx(floor["stereo_nav_env_us"] / floor["trivial_env_us"])


def test_learner_benchmark_writes_its_table(tmp_path: Path):
    out = tmp_path / "learner.json"
    learner.main(["--out", str(out), "--batch-sizes", "1", "8", "--frames-b1", "60", "--calls", "3",
                  "--repeats", "1"])  # fmt: skip
    result = json.loads(out.read_text())
    assert [(r["batch_size"], r["column_features"]) for r in result["rows"]] == [(1, True), (1, False), (8, True)]
    assert all(r["fraction_of_floor_70_cells"] > 0 for r in result["rows"][:2])
    assert result["rows"][2]["fraction_of_floor_70_cells"] is None
    assert result["trivial_env_floor_steps_per_s"] > 0
