"""Smoke runs of the recipes with tiny budgets: they run end to end and write their outputs."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest
import torch

from helpers import RECIPES, run_recipe, summary_of
from torchrl_stereonav.config import PRESETS



def test_demo_rollout(tmp_path: Path, capsys: pytest.CaptureFixture):
    out = tmp_path / "demo"
    run_recipe("demo_rollout.py", "--out", str(out), "--starts", "12", "--env.max_episode_steps", "30",
               "--no-progress")  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    config = json.loads((out / "config.json").read_text())
    assert config["starts"] == 12 and config["env"]["max_episode_steps"] == 30
    assert results["starts"] == 12 and results["seeds"] == [0] and len(results["runs"]) == 1
    (run,) = results["runs"]
    assert 1 <= run["oracle_min_steps"] <= run["oracle_mean_steps"] <= run["oracle_max_steps"]
    assert 0.0 <= run["random_success_rate"] <= 1.0
    assert results["summary"]["random_success_rate"]["mean"] == run["random_success_rate"]
    assert results["wall_seconds"] > 0
    assert any(out.rglob("*.csv")), "the TorchRL CSV logger wrote no metrics"
    stdout = capsys.readouterr().out
    assert "config:" in stdout
    assert summary_of(stdout, 1).startswith(f"summary: oracle steps {run['oracle_mean_steps']:.2f}, random caught ")


def test_state_map_recipe(tmp_path: Path, capsys: pytest.CaptureFixture):
    out = tmp_path / "state_map"
    run_recipe("state_map.py", "--out", str(out), "--seeds", "3", "5-6", "--episodes", "3", "--eval.starts", "5",
               "--env.max_episode_steps", "40", "--agent.lam", "0.5", "--no-progress")  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    config = json.loads((out / "config.json").read_text())
    assert config["seeds"] == [3, 5, 6] and config["agent"]["lam"] == 0.5 and config["agent"]["alpha"] == 0.6
    assert config["env"]["max_episode_steps"] == 40 and config["eval"]["starts"] == 5
    assert config["preset"] == "best" and config["agent"]["n_x"] == 10 and config["agent"]["n_d"] == 6
    assert config["agent"]["split_visits"] == 100
    runs = results["runs"]
    assert [r["seed"] for r in runs] == [3, 5, 6]
    for run in runs:
        for key in ("initial_cells", "final_cells", "new_cells", "train_episodes", "eval_mean_steps",
                    "eval_success_rate", "oracle_mean_steps", "steps_ratio_to_oracle", "spl"):  # fmt: skip
            assert key in run, key
        assert run["initial_cells"] == 10 * 6 and run["train_episodes"] == 3  # the best preset's 10 x 6 start
        assert run["final_cells"] == run["initial_cells"] + run["new_cells"]
        assert 0.0 <= run["eval_success_rate"] <= 1.0 and 0.0 <= run["spl"] <= 1.0
        assert run["steps_ratio_to_oracle"] == pytest.approx(run["eval_mean_steps"] / run["oracle_mean_steps"])
        assert run["eval_lost_loops"] + run["eval_turn_loops"] <= round(5 * (1 - run["eval_success_rate"]))
    mean = results["summary"]["eval_mean_steps"]
    assert mean["n"] == 3 and mean["mean"] == pytest.approx(sum(r["eval_mean_steps"] for r in runs) / 3)
    assert mean["ci95_low"] <= mean["mean"] <= mean["ci95_high"]
    assert results["wall_seconds"] > 0
    caught = results["summary"]["eval_success_rate"]
    assert f"summary: caught {caught['mean']:.1%} [{caught['ci95_low']:.1%}, " in summary_of(capsys.readouterr().out, 3)
    for figure in ("state_map.png", "learning_curve.png"):
        assert (out / figure).stat().st_size > 5000, figure
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["seed3.pt", "seed5.pt", "seed6.pt"]
    assert any(out.rglob("episode_steps.csv"))
    # recipes/evaluate.py rebuilds every seed from its checkpoint: on the recipe's own start
    # set it gives the recipe's figures exactly; another start seed is another set.
    run_recipe("evaluate.py", "--run", str(out), "--eval.starts", "5", "--eval.seed", "2024", "--out",
               str(tmp_path / "same.json"), "--no-progress")  # fmt: skip
    same = json.loads((tmp_path / "same.json").read_text())
    assert [r["seed"] for r in same["runs"]] == [3, 5, 6] and same["max_steps"] is None and same["ties"] == "random"
    for mine, theirs in zip(same["runs"], runs):
        assert (mine["success_rate"], mine["mean_steps"], mine["steps_ratio_to_oracle"], mine["spl"], mine["new_cells"]) \
            == (theirs["eval_success_rate"], theirs["eval_mean_steps"], theirs["steps_ratio_to_oracle"], theirs["spl"],
                theirs["new_cells"])  # fmt: skip
    assert same["summary"]["success_rate"]["n"] == 3
    assert same["worst_seed_success_rate"] == min(r["eval_success_rate"] for r in runs)
    # Every failed test is counted once, by how it ended, per seed and in all.
    for mine in same["runs"]:
        assert sum(mine["failures"].values()) == round(5 * (1 - mine["success_rate"]))
    assert same["failures"] == {k: sum(r["failures"][k] for r in same["runs"]) for k in ("lost_loop", "turn_loop", "other")}
    logged = (out / "evaluate_5_2024" / "scalars" / "evaluate" / "spl.csv").read_text().split()
    assert logged == [f"{r['seed']},{float(r['spl'])}" for r in same["runs"]]  # each seed's figures, by seed
    run_recipe("evaluate.py", "--run", str(out), "--eval.starts", "5", "--eval.seed", "2024", "--seeds", "5-6",
               "--out", str(tmp_path / "some.json"), "--no-progress")  # fmt: skip
    assert json.loads((tmp_path / "some.json").read_text())["runs"] == same["runs"][1:]
    with pytest.raises(SystemExit, match=r"--seeds \[4\] are not seeds of the run"):
        run_recipe("evaluate.py", "--run", str(out), "--seeds", "4-5", "--no-progress")
    run_recipe("evaluate.py", "--run", str(out), "--eval.starts", "7", "--eval.seed", "9", "--eval.ties", "first", "--no-progress")
    other = json.loads((out / "evaluate_7_9.json").read_text())
    assert other["starts"] == 7 and other["oracle_mean_steps"] != same["oracle_mean_steps"] and other["ties"] == "first"
    # The first seed's greedy paths beside the oracle's, and one test as an animation.
    run_recipe("evaluate.py", "--run", str(out), "--eval.starts", "5", "--eval.seed", "2024", "--paths", "3",
               "--animate", "1", "--eval.max-steps", "6", "--out", str(tmp_path / "drawn.json"), "--no-progress")  # fmt: skip
    from PIL import Image

    assert (out / "paths.png").stat().st_size > 5000
    with Image.open(out / "test_1.gif") as gif:  # a frame per step, the start first
        assert 2 <= gif.n_frames <= 7 and gif.size == (720, 302)
    for bad, message in ((["--paths", "6"], "paths must be <= eval.starts"), (["--animate", "5"], r"animate must be a test in \[0, 4\]")):
        capsys.readouterr()
        with pytest.raises(SystemExit):
            run_recipe("evaluate.py", "--run", str(out), "--eval.starts", "5", *bad, "--no-progress")
        assert re.search(message, capsys.readouterr().err)
    (out / "checkpoints" / "seed5.pt").unlink()
    with pytest.raises(SystemExit, match=r"lacks the checkpoints of seeds \[5\]"):
        run_recipe("evaluate.py", "--run", str(out), "--no-progress")
    with pytest.raises(SystemExit, match="holds no checkpoints"):
        run_recipe("evaluate.py", "--run", str(tmp_path / "nothing"), "--no-progress")


def test_scene_recipe(tmp_path: Path):
    out = tmp_path / "scene"
    run_recipe("scene.py", "--out", str(out))
    (results,) = json.loads((out / "results.json").read_text())["runs"]
    assert results["pseudo_disparity"] == results["x_left"] - results["x_right"]
    assert abs(results["pseudo_disparity"] - results["pseudo_disparity_eq4"]) <= 1.0
    assert abs(results["width_estimate_eq6_m"] - results["target_width_m"]) < 0.01
    assert (out / "scene.png").stat().st_size > 5000


def test_initial_resolution_recipe(tmp_path: Path):
    out = tmp_path / "fig7"
    run_recipe("initial_resolution.py", "--out", str(out), "--segments", "10", "3", "--seeds", "0-1",
               "--episodes", "1", "2", "--eval.starts", "4", "--agent.greedy-prob", "0.9", "--no-progress")  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    # Every preset by default, each with the --agent.* option on top.
    assert results["presets"] == {name: dataclasses.asdict(agent.replace(greedy_prob=0.9))
                                  for name, agent in PRESETS.items()}  # fmt: skip
    assert set(results["summary"]) == {"paper", "best", "best_static"} and results["episodes"] == [1, 2]
    for preset, curves in results["summary"].items():
        assert set(curves) == {"10", "3"}
        for segments, curve in curves.items():
            assert [p["episodes"] for p in curve] == [1, 2]
            seeds = [r for r in results["runs"] if r["segments"] == int(segments) and r["preset"] == preset]
            assert [r["seed"] for r in seeds] == [0, 1]
            for i, point in enumerate(curve):
                mean = sum(r["points"][i]["mean_steps"] for r in seeds) / 2
                assert point["mean_steps"]["mean"] == pytest.approx(mean) and point["mean_steps"]["n"] == 2
    assert len(results["runs"]) == 3 * 2 * 2 and results["oracle_mean_steps"] > 1
    # The presets learn differently (best_static splits no loops: fewer cells on 3 x 7 here).
    cells = {(r["preset"], r["segments"], r["seed"]): r["points"][-1]["num_cells"] for r in results["runs"]}
    assert any(cells["paper", n, s] != cells["best_static", n, s] for n in (10, 3) for s in (0, 1))
    assert (out / "initial_resolution.png").stat().st_size > 5000
    one = tmp_path / "fig7_paper"
    run_recipe("initial_resolution.py", "--out", str(one), "--segments", "3", "--seeds", "0-1", "--episodes", "1",
               "2", "--eval.starts", "4", "--agent.greedy-prob", "0.9", "--preset", "paper", "--no-progress")  # fmt: skip
    alone = json.loads((one / "results.json").read_text())
    assert list(alone["presets"]) == ["paper"]
    assert alone["summary"]["paper"]["3"] == results["summary"]["paper"]["3"]


def test_width_transfer_recipe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from torchrl_stereonav.sweep import load_script

    recipe = load_script(RECIPES / "width_transfer.py")
    out = tmp_path / "width"
    # 0.0785 m is the widest the task takes (d' >= 1 px at the catch zone): its online
    # estimates reach the baseline at a distance, and are counted, not a traceback.
    args = ["--out", str(out), "--seeds", "0-1", "--episodes", "2", "--eval.starts", "4",
            "--widths", "0.03", "0.06", "0.0785", "--no-progress"]  # fmt: skip
    original, calls = recipe.test_runs, [0]

    def fails_on_the_last_width(*a, **k):  # a later stage fails once: nothing done before is lost
        calls[0] += 1
        if calls[0] == 11:
            raise RuntimeError("a failure in the third width")
        return original(*a, **k)

    monkeypatch.setattr(recipe, "test_runs", fails_on_the_last_width)
    with pytest.raises(RuntimeError, match="third width"):
        run_recipe("width_transfer.py", *args)
    monkeypatch.undo()
    partial = json.loads((out / "results.json").read_text())
    assert not partial["complete"] and set(partial["summary"]) == {"0.03", "0.06"}
    assert torch.load(out / "resume.pt", weights_only=True)["stage"] == "train"  # the training is kept
    run_recipe("width_transfer.py", *args, "--resume")
    results = json.loads((out / "results.json").read_text())
    assert results["complete"] and results["summary"]["0.06"] == partial["summary"]["0.06"]
    summary = results["summary"]
    assert set(summary) == {"0.03", "0.06", "0.0785"}
    for row in summary.values():
        assert set(row) == {"raw", "given_width", "estimated_width", "given_width_shifted", "estimated_width_shifted",
                            "oracle_mean_steps"}  # fmt: skip
        for mode in ("estimated_width", "estimated_width_shifted"):
            counted = row[mode]["clipped_estimates"]
            assert 0 <= counted["steps"] <= counted["of"] and counted["of"] > 0
    assert summary["0.0785"]["estimated_width"]["clipped_estimates"]["steps"] > 0
    assert summary["0.03"]["estimated_width"]["clipped_estimates"]["steps"] == 0
    # On the training width the given-width mapping is the identity, seed by seed; the tests run
    # on each width's own target.
    for run in results["runs"]:
        assert run["table"]["0.06"]["raw"] == run["table"]["0.06"]["given_width"] == \
            run["table"]["0.06"]["given_width_shifted"]  # fmt: skip
        assert run["table"]["0.03"]["raw"] != run["table"]["0.06"]["raw"]
    assert [r["seed"] for r in results["runs"]] == [0, 1]
    assert (out / "width_transfer.png").stat().st_size > 5000


def test_dqn_features_recipe_trains_its_seeds_as_one_program(tmp_path: Path):
    out = tmp_path / "dqn"
    run_recipe("dqn_features.py", "--out", str(out), "--seeds", "0-1", "--frames", "512", "--dqn.envs", "4",
               "--dqn.batch_size", "32", "--eval.starts", "4", "--no-progress")  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    runs = results["runs"]
    assert [r["seed"] for r in runs] == [0, 1] and all(r["train_frames"] == 512 for r in runs)
    for key in ("eval_success_rate", "eval_mean_steps", "steps_ratio_to_oracle", "spl"):
        values = [r[key] for r in runs]
        assert results["summary"][key]["mean"] == pytest.approx(sum(values) / 2), key
        assert results["summary"][key]["ci95_low"] <= results["summary"][key]["mean"] <= results["summary"][key]["ci95_high"]
    assert runs[0]["train_catches"] != runs[1]["train_catches"] or runs[0]["eval_mean_steps"] != runs[1]["eval_mean_steps"]
    saved = torch.load(out / "networks.pt", weights_only=True)
    assert saved["seeds"] == [0, 1] and saved["network"]["weights.0"].shape == (2, 2, 64)
    assert (out / "learning_curve.png").stat().st_size > 5000
    losses = next(out.rglob("loss.csv")).read_text().splitlines()
    assert len(losses) == 512 // 64  # one mean loss per batch (the first batch already holds a 32-row sample)


@pytest.mark.parametrize("observation", ["features", "pixels"])
def test_ppo_recipe_trains_its_seeds_as_one_program(tmp_path: Path, observation):
    out = tmp_path / "ppo"
    run_recipe("ppo.py", "--out", str(out), "--seeds", "3-4", "--frames", "256", "--ppo.envs", "8",
               "--ppo.frames-per-batch", "128", "--ppo.minibatch-size", "64", "--ppo.observation", observation,
               "--eval.starts", "3", "--no-progress", "--no-figures")  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    assert [r["seed"] for r in results["runs"]] == [3, 4] and all(r["train_frames"] == 256 for r in results["runs"])
    assert results["summary"]["eval_success_rate"]["n"] == 2
    config = json.loads((out / "config.json").read_text())
    assert config["env"]["pixel_block"] == ([240, 4] if observation == "pixels" else None)
    saved = torch.load(out / "networks.pt", weights_only=True)
    assert saved["observation"] == ("pixels" if observation == "pixels" else "observation")
    if observation == "pixels":  # the column profiles of both 80-column images and their peaks
        assert saved["network"]["mlp.weights.0"].shape == (2, 2 * 80 + 2, 64)
    else:
        assert saved["network"]["weights.0"].shape == (2, 2, 64)


def test_qlambda_network_recipe_trains_its_seeds_as_one_program(tmp_path: Path):
    out = tmp_path / "qlambda_network"
    run_recipe("qlambda_network.py", "--out", str(out), "--seeds", "0-1", "--frames", "256", "--qlambda.envs", "4",
               "--eval.starts", "3", "--no-progress")  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    runs = results["runs"]
    assert [r["seed"] for r in runs] == [0, 1] and all(r["train_frames"] == 256 for r in runs)
    assert results["summary"]["eval_success_rate"]["n"] == 2
    config = json.loads((out / "config.json").read_text())
    assert config["qlambda"]["lost_credit"] == "pair" and config["qlambda"]["envs"] == 4
    saved = torch.load(out / "networks.pt", weights_only=True)
    assert saved["seeds"] == [0, 1] and saved["network"]["weights.0"].shape == (2, 2, 64)
    losses = next(out.rglob("loss.csv")).read_text().splitlines()
    assert len(losses) == 256 // 4  # one mean squared TD error per step of the robots
    assert (out / "learning_curve.png").stat().st_size > 5000


