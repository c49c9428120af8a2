"""Checkpoints: nothing learned is lost, nothing wrong is loaded, a failed load changes nothing."""

from __future__ import annotations

import math
import tomllib
import zipfile
from pathlib import Path

import pytest
import torch

from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.config import AgentConfig
from torchrl_stereonav.training import OnlineTrainer, load_checkpoint, save_checkpoint

from helpers import assert_same_state


def trainer(seed=(0, 1), **env) -> OnlineTrainer:
    return OnlineTrainer(StereoNavEnv(batch_size=[len(seed), 2], seed=list(seed), **env), AgentConfig(alpha_visits=5))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    t = trainer()
    t.run(episodes=3)
    path = tmp_path_factory.mktemp("ckpt") / "good.pt"
    save_checkpoint(t, path)
    return path


def junk_files(folder: Path) -> dict[str, Path]:
    files = {"text": b"epoch 3, loss 0.1\n" * 20, "empty": b"", "bytes": bytes(range(256)) * 4}
    paths = {}
    for name, data in files.items():
        paths[name] = folder / f"{name}.pt"
        paths[name].write_bytes(data)
    with zipfile.ZipFile(folder / "zip.pt", "w") as archive:  # a zip, like torch.save's, of junk
        archive.writestr("archive/data.pkl", b"\x80\x02}q\x00.junk")
        archive.writestr("archive/version", "3\n")
    paths["zip"] = folder / "zip.pt"
    with zipfile.ZipFile(folder / "zip2.pt", "w") as archive:
        archive.writestr("x/data.pkl", b"not a pickle")
    paths["zip2"] = folder / "zip2.pt"
    return paths


def test_junk_files_are_clear_errors(tmp_path):
    for name, path in junk_files(tmp_path).items():
        # (the first zip holds a valid pickle of an empty dict: readable, but no checkpoint)
        with pytest.raises(ValueError, match="not a readable checkpoint|not a torchrl_stereonav.trainer/4 checkpoint"):
            load_checkpoint(trainer(), path)
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        load_checkpoint(trainer(), tmp_path / "missing.pt")


def test_an_older_format_is_named_as_such():
    # Format 4 (the compiled core: counter-based streams, the env's arrays) changed the env's state.
    state = trainer().state_dict()
    state["format"] = "torchrl_stereonav.trainer/3"
    target = trainer()
    before = target.state_dict()
    with pytest.raises(ValueError, match="trainer/4 checkpoint .*trainer/3.*older torchrl_stereonav"):
        target.load_state_dict(state)
    assert torch.equal(target.state_dict()["td"]["start_pose"], before["td"]["start_pose"])


@pytest.mark.parametrize(
    "env",
    [{"target_width": 0.05}, {"max_episode_steps": 100}, {"image_width": 160}, {"column_features": False},
     {"random_target": True}],
)
def test_a_checkpoint_of_another_env_config_is_refused(saved, env):
    with pytest.raises(ValueError, match="env_config"):
        load_checkpoint(trainer(**env), saved)


def tamper(state: dict, change) -> dict:
    change(state)
    return state


TAMPERED = {
    "float32 table": (lambda s: s["q"].update(table=s["q"]["table"].float()), "TabularQ 'table' must be torch.float64"),
    "NaN in the table": (lambda s: s["q"]["table"].view(-1).__setitem__(3, math.nan), "'table' must be finite"),
    "trace index out of range": (lambda s: s["learner"]["index"].view(-1).__setitem__(0, 10**9), "'index' must be <="),
    "negative trace index": (lambda s: s["learner"]["index"].view(-1).__setitem__(0, -1), "'index' must be >= 0"),
    "trace length out of range": (lambda s: s["learner"]["length"].__setitem__(0, 10**6), "'length' must be <="),
    "NaN trace value": (lambda s: s["learner"]["value"].view(-1).__setitem__(0, math.nan), "'value' must be finite"),
    "negative visits": (lambda s: s["learner"]["visits"].__setitem__(0, -1.0), "'visits' must be >= 0"),
    "traces of other robots": (lambda s: s["learner"].update(
        robots=3, index=s["learner"]["index"][:3], value=s["learner"]["value"][:3],
        length=s["learner"]["length"][:3]), "3 robots"),  # fmt: skip
    "NaN robot pose": (lambda s: s["env"]["pose"].view(-1).__setitem__(2, math.nan), "'pose' must be finite"),
    "robot outside the arena": (lambda s: s["env"]["pose"].view(-1).__setitem__(0, 9.0), "'pose[x, y]' must be <="),
    "target outside the arena": (lambda s: s["env"]["target"].view(-1).__setitem__(0, -1.0), "'target' must be >= 0"),
    "steps past the cap": (lambda s: s["env"]["steps"].view(-1).__setitem__(0, 10**4), "'steps' must be <="),
    "negative stream counter": (lambda s: s["env"]["counters"].__setitem__(0, -1), "'counters' must be >= 0"),
    "negative frame counter": (lambda s: s["counters"]["frames"].__setitem__(0, -5), "'frames' must be >= 0"),
    "NaN episode return": (lambda s: s["episode"]["return"].__setitem__(0, math.nan), "'return' must be finite"),
    "pending action out of range": (lambda s: s["td"]["action"].view(-1).__setitem__(0, 7), "'action' must be <="),
    "pending step missing a key": (lambda s: s["td"].pop("physical_state"), "pending step has keys"),
    "pending cell not the map's": (lambda s: s["td"]["state_index"].view(-1).__setitem__(0, 69 - int(
        s["td"]["state_index"].view(-1)[0] == 69)), "does not match"),  # fmt: skip
    "map boxes not a partition": (lambda s: s["transform"]["_map.boxes"][0, 0].__setitem__(1, 300), "partition"),
    "negative split counter": (lambda s: s["trigger"]["splits"].__setitem__(0, -1), "SplitTrigger state"),
    "another seed's exploration stream": (lambda s: s["exploration"]["keys"].__setitem__(0, 12345), "keys"),
    "exploration counters of another shape": (lambda s: s["exploration"].update(counters=torch.zeros(3, dtype=torch.int64)),
                                              "'counters' must have shape"),  # fmt: skip
    "agent entry not a dict": (lambda s: s.update(agent=[1, 2]), "'agent' must be a dict"),
}


@pytest.mark.parametrize("name", sorted(TAMPERED))
def test_tampered_checkpoints_are_refused_and_change_nothing(saved, tmp_path, name):
    change, message = TAMPERED[name]
    state = tamper(torch.load(saved, weights_only=True), change)
    bad = tmp_path / "bad.pt"
    save_checkpoint(state, bad)
    target = trainer()
    target.run(episodes=1)
    before = target.state_dict()
    with pytest.raises(ValueError, match="checkpoint") as error:
        load_checkpoint(target, bad)
    assert message in str(error.value), str(error.value)
    assert_same_state(target.state_dict(), before)  # nothing applied
    # ... and the untouched checkpoint still loads into it.
    load_checkpoint(target, saved)
    assert_same_state(target.state_dict(), torch.load(saved, weights_only=True))


def test_an_interrupted_save_keeps_the_previous_checkpoint(saved, tmp_path, monkeypatch):
    path = tmp_path / "run.pt"
    path.write_bytes(saved.read_bytes())
    t = trainer()
    t.run(episodes=5)

    def broken_save(obj, file, *args, **kwargs):
        file.write(b"half a checkpoint")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(t, path)
    monkeypatch.undo()
    assert path.read_bytes() == saved.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.pt"]  # no temporary left behind


def test_the_torch_floor_excludes_the_weights_only_bypass():
    # CVE-2025-32434: torch.load(weights_only=True) could run code before torch 2.6.
    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]
    torch_pin = [d for d in project["dependencies"] if d.startswith("torch>")]
    assert torch_pin == ["torch>=2.6,<3"]


def test_joined_checkpoints_name_the_file_that_does_not_join(saved, tmp_path):
    from torchrl_stereonav.training import trainer_from_checkpoints

    batch = trainer(seed=(4, 8, 1))
    batch.run(episodes=3)
    paths = [tmp_path / f"seed{seed}.pt" for seed in (4, 8, 1)]
    for run, path in enumerate(paths):
        save_checkpoint(batch, path, run=run)
    joined = trainer_from_checkpoints(reversed(paths))  # any order: the runs follow the paths
    assert list(joined.seeds) == [1, 8, 4]
    assert torch.equal(joined.q.values, batch.q.values.flip(0))
    other = OnlineTrainer(StereoNavEnv(batch_size=[1, 2], seed=[5]), AgentConfig(lam=0.5))
    save_checkpoint(other, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=rf"{tmp_path / 'other.pt'}.*'agent' differs from that of .*seed4.pt"):
        trainer_from_checkpoints([paths[0], tmp_path / "other.pt"])
    wider = OnlineTrainer(StereoNavEnv(batch_size=[1, 3], seed=[5]), AgentConfig(alpha_visits=5))
    save_checkpoint(wider, tmp_path / "wider.pt")
    with pytest.raises(ValueError, match=r"wider.pt'.*B = 3"):
        trainer_from_checkpoints([paths[0], tmp_path / "wider.pt"])
    state = tamper(torch.load(paths[1], weights_only=True), TAMPERED["NaN in the table"][0])
    save_checkpoint(state, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match=r"nan.pt'.*'table' must be finite"):  # found by loading each alone
        trainer_from_checkpoints([paths[0], tmp_path / "nan.pt"])
    with pytest.raises(ValueError, match="at least one checkpoint"):
        trainer_from_checkpoints([])
