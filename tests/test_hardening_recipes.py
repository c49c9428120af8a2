"""Recipes never lose or mix a run: refused output folders, options checked before anything
is written, Ctrl-C checkpoints, and --resume gives the uninterrupted result."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from helpers import interrupt_at, run_recipe

TIMINGS = ("wall_seconds", "train_seconds")


def results(out: Path) -> dict:
    data = json.loads((out / "results.json").read_text())
    return {k: v for k, v in data.items() if k not in TIMINGS}


def logs(out: Path) -> dict[str, str]:
    return {str(p.relative_to(out)): p.read_text() for p in sorted(out.rglob("*.csv"))}


def status(out: Path) -> dict:
    return json.loads((out / "status.json").read_text())


SMALL = {
    "state_map.py": ["--seeds", "0-1", "--episodes", "12", "--checkpoint-every", "3", "--eval.starts", "4",
                     "--env.max_episode_steps", "60"],
    "width_transfer.py": ["--seeds", "0-1", "--episodes", "8", "--checkpoint-every", "3", "--eval.starts", "4",
                          "--widths", "0.03", "0.06", "--env.max_episode_steps", "60"],
    "initial_resolution.py": ["--seeds", "0-1", "--segments", "10", "3", "--episodes", "1", "3", "6",
                              "--checkpoint-every", "2", "--eval.starts", "4", "--env.max_episode_steps", "60"],
}  # fmt: skip




# Steps counted from each process's start (the runs take 587, 428 and 668 steps); the second
# interrupt of initial_resolution lands in its second resolution.
@pytest.mark.parametrize("recipe, steps", [("state_map.py", (150, 200)), ("width_transfer.py", (40, 200)),
                                           ("initial_resolution.py", (30, 400))])  # fmt: skip
def test_ctrl_c_then_resume_equals_an_uninterrupted_run(tmp_path, monkeypatch, recipe, steps):
    args = [*SMALL[recipe], "--no-progress", "--no-figures"]
    whole = tmp_path / "whole"
    run_recipe(recipe, "--out", str(whole), *args)
    assert not list(whole.glob("*.png"))  # --no-figures
    out = tmp_path / "cut"
    for step in steps:  # interrupted twice, resumed twice
        interrupt_at(monkeypatch, step)
        with pytest.raises(SystemExit) as stopped:
            run_recipe(recipe, "--out", str(out), *args, *(["--resume"] if out.exists() else []))
        monkeypatch.undo()
        assert stopped.value.code == 130
        assert status(out) == {"complete": False, "interrupted": True}
        assert (out / "resume.pt").exists() and not (out / "results.json").exists()
    run_recipe(recipe, "--out", str(out), *args, "--resume")
    assert results(out) == results(whole)
    assert logs(out) == logs(whole)
    assert status(out) == {"complete": True, "interrupted": False}
    assert not (out / "resume.pt").exists()
    if recipe == "state_map.py":  # the per-seed checkpoints too, byte for byte
        for seed in (0, 1):
            name = f"checkpoints/seed{seed}.pt"
            import torch

            from helpers import assert_same_state

            assert_same_state(torch.load(out / name, weights_only=True), torch.load(whole / name, weights_only=True))


def test_a_non_empty_out_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--out", str(out), *SMALL["state_map.py"], "--episodes", "2", "--no-progress"]
    run_recipe("state_map.py", *args)
    first = results(out)
    assert sorted(p.name for p in out.glob("*.png")) == ["learning_curve.png", "state_map.png"]
    rows = {k: len(v.splitlines()) for k, v in logs(out).items()}
    (out / "stray.txt").write_text("from another run")
    with pytest.raises(SystemExit, match="not empty: pass --overwrite"):
        run_recipe("state_map.py", *args)
    assert (out / "stray.txt").exists() and results(out) == first
    args.append("--no-figures")  # the same results without the figures
    run_recipe("state_map.py", *args, "--overwrite")
    assert not (out / "stray.txt").exists()  # emptied first: nothing of the old run is mixed in
    assert results(out) == first and not list(out.glob("*.png"))
    assert {k: len(v.splitlines()) for k, v in logs(out).items()} == rows  # CSVs not appended to
    with pytest.raises(SystemExit, match="is complete"):
        run_recipe("state_map.py", *args, "--resume")
    with pytest.raises(SystemExit, match="not both"):
        run_recipe("state_map.py", *args, "--resume", "--overwrite")
    with pytest.raises(SystemExit, match="no run to resume"):
        run_recipe("state_map.py", "--out", str(tmp_path / "none"), "--resume", "--no-progress")


def test_resume_refuses_another_config(tmp_path, monkeypatch):
    out = tmp_path / "run"
    args = ["--out", str(out), *SMALL["state_map.py"], "--no-progress", "--no-figures"]
    interrupt_at(monkeypatch, 100)
    with pytest.raises(SystemExit):
        run_recipe("state_map.py", *args)
    monkeypatch.undo()
    with pytest.raises(SystemExit, match="another config"):
        run_recipe("state_map.py", *args, "--agent.lam", "0", "--resume")
    monkeypatch.chdir(tmp_path)  # the same folder, spelt relative: resumes
    run_recipe("state_map.py", "--out", "run", *args[2:], "--resume")
    assert status(out)["complete"]


@pytest.mark.parametrize(
    "recipe, bad",
    [
        ("state_map.py", ["--agent.n_x", "0"]),
        ("state_map.py", ["--agent.n_x", "400"]),
        ("state_map.py", ["--agent.alpha", "2"]),
        ("state_map.py", ["--episodes", "-1"]),
        ("state_map.py", ["--episodes", "0"]),
        ("state_map.py", ["--eval.starts", "0"]),
        ("state_map.py", ["--checkpoint-every", "0"]),
        ("state_map.py", ["--seeds", "1.5"]),
        ("state_map.py", ["--env.target_width", "0.09"]),
        ("state_map.py", ["--env.hfov_deg", "179.9"]),
        ("state_map.py", ["--checkpoint-seconds", "-1"]),
        ("initial_resolution.py", ["--checkpoint-every", "0"]),
        ("width_transfer.py", ["--widths", "0.09"]),
        ("width_transfer.py", ["--episodes", "0"]),
        ("initial_resolution.py", ["--episodes", "5", "2"]),
        ("initial_resolution.py", ["--segments", "400"]),
        ("initial_resolution.py", ["--agent.n_x", "20"]),  # segments set n_x: refused, not overridden
        ("dqn_features.py", ["--eval.starts", "0"]),
        ("dqn_features.py", ["--frames", "0"]),
        ("dqn_features.py", ["--dqn.lr", "nan"]),
        ("dqn_features.py", ["--device", "cuda:7"]),
        ("dqn_features.py", ["--dqn.observation", "pixels"]),  # without --env.pixel_block
        ("ppo.py", ["--device", "cuda:7"]),
        ("ppo.py", ["--ppo.minibatch_size", "300"]),
        ("ppo.py", ["--ppo.observation", "rgb"]),
        ("dqn_features.py", ["--dqn.buffer_size", "0"]),
        ("qlambda_network.py", ["--qlambda.optimizer", "rmsprop"]),
        ("qlambda_network.py", ["--qlambda.observation", "pixels"]),  # without --env.pixel_block
        ("demo_rollout.py", ["--starts", "0"]),
        ("scene.py", ["--pose", "0.1", "0.1", "3.1"]),
    ],
)
def test_bad_options_are_refused_before_anything_is_written(tmp_path, capsys, recipe, bad):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as error:
        run_recipe(recipe, "--out", str(out), *bad)
    assert error.value.code == 2
    message = capsys.readouterr().err
    name = bad[0].lstrip("-").split(".")[-1].replace("-", "_")
    assert name.split("_")[0] in message.replace("-", "_") or "pose" in message, message
    assert not out.exists()


def test_dqn_resume_mid_run_gives_the_uninterrupted_run(tmp_path, monkeypatch):
    args = ["--seeds", "0-2", "--frames", "512", "--dqn.envs", "4", "--dqn.batch_size", "32", "--eval.starts", "4",
            "--no-progress", "--no-figures", "--checkpoint-seconds", "0"]  # fmt: skip
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    run_recipe("dqn_features.py", "--out", str(whole), *args)
    import recipes.dqn_features as recipe
    from torchrl_stereonav.neural import DQNTrainer

    real = DQNTrainer.run

    def interrupted_halfway(self, frames=None, *, stop=None, **kwargs):
        real(self, 256, stop=stop, **kwargs)  # a checkpoint after every batch, then Ctrl-C
        raise KeyboardInterrupt("interrupted")

    monkeypatch.setattr(DQNTrainer, "run", interrupted_halfway)
    with pytest.raises(KeyboardInterrupt):
        recipe.main(["--out", str(cut), *args])
    monkeypatch.undo()
    (cut / "status.json").write_text(json.dumps({"complete": False, "interrupted": True}))
    assert torch.load(cut / "resume.pt", weights_only=True)["frames"] == 256
    recipe.main(["--out", str(cut), *args, "--resume"])
    drop = ("wall_seconds", "train_seconds")
    clean = lambda r: {k: v for k, v in r.items() if k not in drop}  # noqa: E731
    assert [clean(r) for r in results(cut)["runs"]] == [clean(r) for r in results(whole)["runs"]]
    assert logs(cut) == logs(whole)

def test_a_full_disk_is_one_clear_line_and_the_previous_checkpoint_stays(tmp_path, monkeypatch, capsys):
    import errno

    from torchrl_stereonav import _io

    whole = tmp_path / "whole"
    run_recipe("state_map.py", "--out", str(whole), *SMALL["state_map.py"], "--no-progress", "--no-figures")
    out = tmp_path / "full"
    original, saved = _io._write_all, {}

    def writer_that_fills_the_disk(handle, data):  # the third resume checkpoint finds the disk full
        checkpoints = saved.setdefault("count", 0)
        if len(data) > 10_000:
            saved["count"] = checkpoints + 1
            if checkpoints == 2:
                saved["before"] = (out / "resume.pt").read_bytes()
                original(handle, bytes(data)[: len(data) // 2])  # part of it lands, then ENOSPC
                raise OSError(errno.ENOSPC, "No space left on device")
        original(handle, data)

    from torchrl_stereonav.training import loop as training

    monkeypatch.setattr(training, "_CHUNK_ROBOT_STEPS", 1)  # a resume checkpoint every 3 episodes
    monkeypatch.setattr(_io, "_write_all", writer_that_fills_the_disk)
    capsys.readouterr()
    with pytest.raises(SystemExit) as stopped:  # a resume checkpoint at every point (not once a minute)
        run_recipe("state_map.py", "--out", str(out), *SMALL["state_map.py"], "--no-progress", "--no-figures",
                   "--checkpoint-seconds", "0")  # fmt: skip
    assert stopped.value.code == 1
    lines = capsys.readouterr().err.strip().splitlines()
    size = len(saved["before"])  # the checkpoints of this run have about the same size
    assert len(lines) == 1 and lines[0].startswith(f"error: the disk is full: writing {out / 'resume.pt'} (")
    assert "bytes) failed, and the previous file there is unchanged" in lines[0]
    written = int(lines[0].split("(")[1].split(" bytes")[0].replace(",", ""))
    assert abs(written - size) < size // 4
    assert (out / "resume.pt").read_bytes() == saved["before"]  # intact, and no temporary file is left
    assert sorted(p.name for p in out.iterdir() if p.name.endswith(".tmp")) == []
    monkeypatch.undo()
    run_recipe("state_map.py", "--out", str(out), *SMALL["state_map.py"], "--no-progress", "--no-figures", "--resume")
    assert results(out) == results(whole)


def test_resume_checkpoints_are_written_once_per_checkpoint_seconds_at_the_end_and_on_ctrl_c(tmp_path, monkeypatch):
    from torchrl_stereonav.rundir import RunDirectory
    from torchrl_stereonav.training import loop as training

    saves = []
    monkeypatch.setattr(RunDirectory, "save", lambda self, state: saves.append(state["records"]["episode"].numel()))
    monkeypatch.setattr(training, "_CHUNK_ROBOT_STEPS", 1)  # the loop stops at every point (3 episodes)
    args = [*SMALL["state_map.py"], "--no-progress", "--no-figures"]
    run_recipe("state_map.py", "--out", str(tmp_path / "zero"), *args, "--checkpoint-seconds", "0")
    assert len(saves) == 4 and saves[-1] == 24  # when the slower seed reaches 3, 6, 9, 12 episodes
    saves.clear()
    run_recipe("state_map.py", "--out", str(tmp_path / "never"), *args, "--checkpoint-seconds", "1e6")
    assert saves == [24]  # the end of training only
    saves.clear()
    interrupt_at(monkeypatch, 40)
    with pytest.raises(SystemExit) as stopped:
        run_recipe("state_map.py", "--out", str(tmp_path / "cut"), *args, "--checkpoint-seconds", "1e6")
    assert stopped.value.code == 130 and len(saves) == 1  # Ctrl-C writes one however long ago the last was


def test_write_json_and_save_atomic_name_the_file_and_size_on_a_full_disk(tmp_path, monkeypatch):
    import errno

    from torchrl_stereonav import _io

    def full(handle, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    _io.write_json(tmp_path / "a.json", {"x": 1})
    monkeypatch.setattr(_io, "_write_all", full)
    with pytest.raises(_io.DiskFullError, match=r"writing .*a\.json \(14 bytes\) failed") as error:
        _io.write_json(tmp_path / "a.json", {"x": 12})
    assert error.value.errno == errno.ENOSPC and error.value.size == 14
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": 1}
    with pytest.raises(_io.DiskFullError, match=r"writing .*b\.pt \([\d,]+ bytes\)"):
        _io.save_atomic({"x": 1}, tmp_path / "b.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]
