"""Smoke runs of the benchmark scripts with tiny budgets: they run and write their JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from benchmarks import cell_policy_bound, env_throughput, learner, learner_variants
from torchrl_stereonav.transforms import HybridStateQuantizer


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


def test_cell_policy_bound_writes_its_table(tmp_path: Path):
    out = tmp_path / "bound.json"
    cell_policy_bound.main(["--out", str(out), "--robots", "40", "--episodes", "2"])
    result = json.loads(out.read_text())
    rows = {row["map"].split(" (")[0]: row for row in result["rows"]}
    assert rows["static 10 x 7"]["cells"] == 70 and rows["full physical grid"]["cells"] == 320 * 160
    # Refining a partition can only raise the share of visits that agree with their cell's vote:
    # the learnt map refines the 10 x 7 grid, and the full grid refines every map.
    learnt = next(row for row in result["rows"] if row["map"].startswith("Figure 6"))
    assert rows["static 10 x 7"]["vote_agreement"] <= learnt["vote_agreement"]
    for row in result["rows"]:
        assert row["vote_agreement"] <= rows["full physical grid"]["vote_agreement"]
    for row in result["rows"]:
        for policy in ("oracle_vote", "value_iteration"):
            assert 0.0 <= row[policy]["success_rate"] <= 1.0


def test_q_iteration_on_hand_made_transitions():
    """Two sampled states: one catches with action 0, the other reaches the first with it."""
    quantizer = HybridStateQuantizer(10, 7)
    state = torch.tensor([[0, 0], [100, 0]])
    nxt = torch.stack([torch.tensor([[0, 0], [0, 0]])] + [state] * 4)  # other actions stay put
    reward = torch.zeros(5, 2, dtype=torch.float64)
    reward[0, 0] = 1000.0
    terminated = torch.zeros(5, 2, dtype=torch.bool)
    terminated[0, 0] = True
    table = cell_policy_bound.iterated_policy(
        quantizer, {"state": state, "next": nxt, "reward": reward, "terminated": terminated}
    ).table
    first, second = quantizer.lookup(state).tolist()
    assert table[first, 0] == 1000.0 and table[second, 0] == pytest.approx(900.0)
    assert table[first, 1:].tolist() == pytest.approx([900.0] * 4)  # stay, then catch
    assert table[second, 1:].tolist() == pytest.approx([810.0] * 4)
    assert table[5].tolist() == [-1e9] * 5  # never sampled


def test_learner_variants_writes_its_table(tmp_path: Path):
    out = tmp_path / "variants.json"
    learner_variants.main(["--out", str(out), "--seeds", "0", "--variants", "paper", "lambda_0",
                           "--checkpoints", "1", "2"])  # fmt: skip
    result = json.loads(out.read_text())
    assert list(result["variants"]) == ["paper", "lambda_0"]
    run = result["variants"]["lambda_0"]["runs"][0]
    assert run["after_1"]["new_cells"] <= run["after_2"]["new_cells"]
    assert run["ambiguous_triggers"] >= 0 and run["loop_triggers"] >= 0
    assert result["variants"]["lambda_0"]["after_2"]["mean_success_rate"] == run["after_2"]["success_rate"]
