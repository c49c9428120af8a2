"""Smoke runs of the benchmark scripts with tiny budgets: they run and write their JSON."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import torch

from benchmarks import bad_inputs, env_throughput, learner
from benchmarks._stamp import ROOT
from experiments import baselines, learner_variants
from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.training import evaluation_starts
from torchrl_stereonav.transforms import HybridStateQuantizer


def test_env_throughput_writes_its_table(tmp_path: Path):
    out = tmp_path / "env.json"
    env_throughput.main(["--out", str(out), "--batch-sizes", "1", "8", "--pixel-batch-sizes", "2",
                         "--seconds", "0.05", "--repeats", "1", "--wrappers", "native", "serial_buffered"])  # fmt: skip
    result = json.loads(out.read_text())
    assert [(r["batch_size"], r["pixels"]) for r in result["rows"]] == [(1, False), (8, False), (2, True)]
    for row in result["rows"]:
        assert row["torchrl_env_steps_per_s"] > 0 and row["numpy_reference_steps_per_s"] > 0
        assert row["ratio_torchrl_over_numpy"] == pytest.approx(
            row["torchrl_env_steps_per_s"] / row["numpy_reference_steps_per_s"]
        )
    floor = result["b1_framework_floor"]["step"]
    assert floor["ratio_to_floor"] == pytest.approx(floor["stereo_nav_env_us"] / floor["trivial_env_us"])
    rates = result["wrappers"]["collector_frames_per_s"]
    assert set(rates) == {"native", "serial_buffered"} and all(rate > 0 for rate in rates.values())


def test_learner_benchmark_writes_its_table(tmp_path: Path):
    out = tmp_path / "learner.json"
    result = learner.main(["--out", str(out), "--runs", "3", "--episodes", "4", "--big-batch", "16", "--big-steps",
                           "10", "--pipeline-steps", "20", "--plain-seeds", "1", "--test-runs", "2", "--test-starts",
                           "4", "--repeats", "1"])  # fmt: skip
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
    runs, plain = result["fused_runs"], result["plain_python"]
    assert runs["steps"] >= 3 * 4 and runs["steps_per_s"] == pytest.approx(runs["steps"] / runs["seconds"])
    assert runs["ratio_to_plain_python"] == pytest.approx(runs["steps_per_s"] / plain["steps_per_s"])
    one = result["fused_runs_one_thread"]
    assert one["steps_per_s"] == pytest.approx(runs["steps"] / one["seconds"])
    assert plain["steps"] >= 400 and result["pipeline_b1"]["steps_per_s"] > 0
    assert result["fused_big_batch"]["steps_per_s"] > 0 and result["greedy_tests"]["seconds"] > 0
    assert result["fused_big_batch_best_static"]["steps_per_s"] > 0
    floor = result["big_batch_floor"]
    assert floor["robots"] == 16 and floor["physics_steps_per_s"] > 0 and floor["physics_and_action_rule_steps_per_s"] > 0
    static = result["fused_runs_best_static"]
    assert static["steps"] >= 3 * 4 and static["steps_per_s"] == pytest.approx(static["steps"] / static["seconds"])
    ratio = result["cost_ratio_320_over_70"]
    assert ratio["preset"] == "best_static" and ratio["runs_b1"] > 0 and ratio["big_batch"] > 0

def test_learner_variants_writes_its_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    out = tmp_path / "variants.json"
    variants = tmp_path / "variants_file.json"
    variants.write_text(json.dumps({"paper": {}, "lambda_0": {"agent.lam": 0.0}}))
    learner_variants.main(["--out", str(out), "--sweep-out", str(tmp_path / "sweep"), "--seeds", "0-1",
                           "--variants", str(variants), "--checkpoints", "1", "2", "--eval-starts", "4"])  # fmt: skip
    result = json.loads(out.read_text())
    assert list(result["variants"]) == ["paper", "lambda_0"] and result["seeds"] == [0, 1]
    runs = result["variants"]["lambda_0"]["runs"]
    assert [r["seed"] for r in runs] == [0, 1]
    assert all(r["after_1"]["new_cells"] <= r["after_2"]["new_cells"] for r in runs)
    assert all(r["ambiguous_triggers"] >= 0 and r["loop_triggers"] >= 0 for r in runs)
    for r in runs:  # the failed tests that ended in loops are some of the failed tests
        for n in (1, 2):
            after = r[f"after_{n}"]
            assert 0 <= after["lost_loops"] + after["turn_loops"] <= round(4 * (1 - after["success_rate"]))
    summary = result["variants"]["lambda_0"]["after_2"]["success_rate"]
    assert summary["n"] == 2 and summary["mean"] == pytest.approx(sum(r["after_2"]["success_rate"] for r in runs) / 2)
    # A preset starting from 3 x 7: without its own segments the common segments=[10] would replace that.
    from torchrl_stereonav.config import PAPER

    monkeypatch.setitem(learner_variants.PRESETS, "coarse", PAPER.replace(n_x=3))
    variants.write_text(json.dumps({"c": {"preset": "coarse"}}))
    with pytest.raises(ValueError, match=r"variant 'c': preset 'coarse' starts from n_x=3.*\"segments\": \[3\]"):
        learner_variants.main(["--out", str(out), "--sweep-out", str(tmp_path / "sweep2"), "--variants", str(variants)])


def test_every_bad_input_is_a_clear_error_and_every_idiom_works(tmp_path: Path):
    out = tmp_path / "bad.json"
    result = bad_inputs.main(["--out", str(out)])
    assert json.loads(out.read_text())["counts"] == result["counts"]
    unclear = [f"{r['outcome']}: {r['case']}: {r['message']}" for r in result["cases"]
               if r["outcome"] not in ("clear", "works")]  # fmt: skip
    assert not unclear, unclear
    assert result["counts"]["bad_inputs"] == result["counts"]["clear"] >= 103
    assert result["idioms"]["works"] == 6


def test_the_bad_input_probe_tells_the_outcomes_apart(tmp_path: Path):
    def case(call, words=("x_name",), idiom=False):
        return bad_inputs.classify(bad_inputs.Case("g", "n", call, words, idiom), timeout=1)[0]

    def hang(folder):
        while True:
            pass

    def wrong_name(folder):
        raise ValueError("something is wrong")

    def clear(folder):
        raise ValueError("x_name must be positive")

    assert case(clear) == "clear"
    assert case(wrong_name) == "obscure"
    assert case(lambda f: 1 / 0) == "obscure"
    assert case(lambda f: None) == "silent"
    assert case(hang) == "hang"
    assert case(lambda f: True, idiom=True) == "works"
    assert case(lambda f: False, idiom=True) == "silent"


def test_baselines_writes_its_table(tmp_path: Path):
    out = tmp_path / "baselines.json"
    variants = tmp_path / "variants_file.json"
    tiny = {"episodes": 2, "eval.starts": 4, "env.max_episode_steps": 40}
    variants.write_text(json.dumps({"paper": {"preset": "paper", **tiny}, "best": {"preset": "best", **tiny}}))
    baselines.main(["--out", str(out), "--sweep-out", str(tmp_path / "sweep"), "--seeds", "0-1",
                    "--variants", str(variants), "--second-starts", "5", "--dqn-seeds", "3",
                    "--figure", str(tmp_path / "profile.png")])  # fmt: skip
    result = json.loads(out.read_text())
    table = result["table"]
    assert list(table) == ["paper", "best", "dqn_features", "dqn_features_paper"] and result["seeds"] == [0, 1]
    for name, budget_of in (("dqn_features", "best"), ("dqn_features_paper", "paper")):  # each row its variant's steps
        assert table[name]["changes"]["frames"] == round(table[budget_of]["train_frames"]["mean"])
    rows = json.loads((tmp_path / "sweep" / "rows.json").read_text())["rows"]
    best = [r for r in rows if r["variant"] == "best"]
    assert table["best"]["caught"]["mean"] == pytest.approx(sum(r["eval_success_rate"] for r in best) / 2)
    assert table["best"]["worst_seed_caught"] == min(r["eval_success_rate"] for r in best)
    second = json.loads((tmp_path / "sweep" / "cells" / "best" / "seeds_0-1" / "evaluate_5_31337.json").read_text())
    assert table["best"]["second_set"]["caught"] == second["summary"]["success_rate"]
    dqn = table["dqn_features"]
    assert dqn["changes"]["frames"] == round(table["best"]["train_frames"]["mean"]) and dqn["caught"]["n"] == 1
    assert table["best"]["per_seed_caught"] == [r["eval_success_rate"] for r in best]
    low, high = table["best"]["caught"]["ci95_low"], table["best"]["caught"]["ci95_high"]
    assert 0.0 <= low <= table["best"]["caught"]["mean"] <= high <= 1.0  # a bounded figure's interval
    assert table["best"]["caught"]["iqm"] == pytest.approx(sum(r["eval_success_rate"] for r in best) / 2)
    assert (tmp_path / "profile.png").stat().st_size > 5000


def test_the_neural_benchmark_writes_every_row(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from benchmarks import neural

    calls = []

    class Done:  # the reference tree's process: its per-seed times
        returncode, stdout, stderr = 0, "training...\n[2.0, 6.0]\n", ""

    real = subprocess.run

    def run(command, **kwargs):
        if command[1:2] != ["-c"]:  # git, for the stamp
            return real(command, **kwargs)
        calls.append((command, kwargs))
        return Done()

    monkeypatch.setattr(neural.subprocess, "run", run)
    out = tmp_path / "neural.json"
    result = neural.main(["--out", str(out), "--seeds", "0-1", "--reference", str(tmp_path), "--reference-seeds", "2",
                          "--frames", "128", "--env-steps", "3", "--no-recipe"])  # fmt: skip
    assert json.loads(out.read_text()) == result and (result["commit"] is None or len(result["commit"].split("+")[0]) == 40)
    stacked, ref = result["dqn_stacked"], result["dqn_reference"]
    (_, (command, kwargs)) = calls  # a warm-up, then the timed run: the reference's package first, in its tree
    assert command[-2:] == ["128", "2"] and kwargs["cwd"] == tmp_path and kwargs["env"]["PYTHONPATH"] == str(tmp_path)
    assert ref["seconds_per_seed"] == [2.0, 6.0] and ref["commit"] == neural.REFERENCE_COMMIT
    # Two batches of 64 steps; the 128-row samples start once 128 are stored: 4 updates, in the second.
    assert stacked["seeds"] == 2 and stacked["frames_per_seed"] == 128 and stacked["updates"] == 4
    assert stacked["frames_per_second"] == pytest.approx(256 / stacked["train_seconds"])
    assert ref["frames_per_second"] == pytest.approx(128 / 4.0) and ref["projected_32_seeds_seconds"] == 32 * 4.0
    if (ROOT / ".git").exists():  # the reference commit holds the one-seed-at-a-time pipeline the row times
        shown = subprocess.run(["git", "show", f"{neural.REFERENCE_COMMIT}:torchrl_stereonav/dqn.py"], cwd=ROOT,
                               capture_output=True, text=True)  # fmt: skip
        assert shown.returncode == 0 and "def train_dqn(" in shown.stdout
    pixels = result["pixel_env"]
    assert pixels["pixels_4x4"]["pixels_shape"] == [2, 60, 80] and pixels["pixels_240x1"]["pixels_shape"] == [2, 1, 320]
    assert all(row["robot_steps_per_second"] > 0 for row in pixels.values())
    assert "skipped" in result["cuda"] or result["cuda"]["device"] == "cuda"


def test_tabular_vs_neural_writes_its_table(tmp_path: Path):
    from benchmarks import tabular_vs_neural

    out = tmp_path / "table.json"
    result = tabular_vs_neural.main(["--out", str(out), "--figure", str(tmp_path / "profile.png"), "--runs",
                                     str(tmp_path / "runs"), "--seeds", "0-1", "--episodes", "2", "--dqn-frames", "128",
                                     "--ppo-frames", "2048", "--qlambda-frames", "64", "--eval-starts", "3"])  # fmt: skip
    table = result["table"]
    assert list(table) == ["best", "dqn_features_equal", "ppo_features_equal", "qlambda_features_equal",
                           "dqn_features", "ppo_features", "ppo_pixels", "qlambda_features"]  # fmt: skip
    frames = table["best"]["frames_per_seed"]
    assert table["dqn_features_equal"]["frames_per_seed"] == -(-frames // 64) * 64  # equal steps, whole batches
    assert table["dqn_features"]["frames_per_seed"] == 128
    assert table["ppo_features_equal"]["frames_per_seed"] == -(-frames // 2048) * 2048
    assert table["qlambda_features_equal"]["frames_per_seed"] == -(-frames // 8) * 8
    assert table["qlambda_features"]["frames_per_seed"] == 64
    for entry in table.values():
        caught = entry["per_seed_caught"]
        assert entry["caught"]["mean"] == pytest.approx(sum(caught) / 2) and entry["worst_seed_caught"] == min(caught)
        assert entry["profile"]["1.0"] == sum(c >= 1.0 for c in caught) / 2
    assert json.loads(out.read_text()) == result and (tmp_path / "profile.png").stat().st_size > 5000



@pytest.mark.slow
def test_long_runs_writes_its_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The main job in a fresh process (2 seeds, 2 episodes), then the table of two episode
    counts for this tree and a reference tree, their rows interleaved and compared with
    the first count's."""
    from benchmarks import long_runs
    from benchmarks._stamp import ROOT

    row = long_runs.one_run(ROOT, 2, "0-1")
    assert row["episodes"] == 2 and 0 < row["train_seconds"] < 60 and row["peak_rss_mib"] > 100
    assert 0 <= row["eval_success_rate"] <= 1
    calls = []

    def fake(tree, episodes, seeds):  # each tree's memory and time double with the episodes
        calls.append((tree, episodes, seeds))
        return {"episodes": episodes, "train_seconds": episodes / 10, "peak_rss_mib": 500.0 + episodes,
                "eval_success_rate": 1.0}  # fmt: skip

    monkeypatch.setattr(long_runs, "one_run", fake)
    out = tmp_path / "long.json"
    result = long_runs.main(["--out", str(out), "--episodes", "10", "20", "--base", "20", "--seeds", "0-3",
                             "--reference", str(ROOT)])  # fmt: skip
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
    warm, rows = [(ROOT, 1, "0-3"), (ROOT.resolve(), 1, "0-3")], [(ROOT, 10, "0-3"), (ROOT.resolve(), 10, "0-3")]
    assert calls == warm + rows + [(ROOT, 20, "0-3"), (ROOT.resolve(), 20, "0-3")]
    for name in ("this", "reference"):
        assert [(r["growth_mib"], r["time_vs_base"]) for r in result["rows"][name]] == [(0.0, 0.5), (10.0, 1.0)]
    with pytest.raises(SystemExit):
        long_runs.main(["--out", str(out), "--episodes", "10", "--base", "20"])
    with pytest.raises(SystemExit):
        long_runs.main(["--out", str(out), "--reference", str(tmp_path)])


def test_batch_against_alone_compares_the_summaries(tmp_path: Path):
    """At a tiny budget a seed in the batch and the seed alone are the same run (to rounding),
    so their tests give the same figures and the difference of the means is 0."""
    from benchmarks import batch_vs_alone

    out = tmp_path / "batch.json"
    result = batch_vs_alone.main(["--out", str(out), "--seeds", "0-1", "--frames", "64", "--eval.starts", "3",
                                  "--learners", "qlambda"])  # fmt: skip
    assert json.loads(out.read_text()) == result and list(result["learners"]) == ["qlambda"]
    for entry in result["learners"].values():
        caught = entry["success_rate"]
        assert caught["per_seed_batch"] == caught["per_seed_alone"] and len(caught["per_seed_batch"]) == 2
        assert caught["batch"]["mean"] == pytest.approx(sum(caught["per_seed_batch"]) / 2)
        assert caught["difference"]["difference"] == 0.0 and caught["agree"]
    with pytest.raises(SystemExit):
        batch_vs_alone.main(["--out", str(out), "--seeds", "0"])
