"""The online loop: determinism, exact resume, checkpoint safety, learning, logging."""

from __future__ import annotations

import pickle

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.record.loggers.csv import CSVLogger

from torchrl_stereonav import StereoNavEnv, _single_robot
from torchrl_stereonav.tabular import TabularQ
from torchrl_stereonav.training import (
    AgentConfig,
    OnlineTrainer,
    evaluate,
    evaluation_starts,
    load_checkpoint,
    save_checkpoint,
)


def trainer(batch=(), seed=0, **agent) -> OnlineTrainer:
    return OnlineTrainer(StereoNavEnv(batch_size=batch, seed=seed), AgentConfig(**agent))


def same_learning(a: OnlineTrainer, b: OnlineTrainer) -> None:
    assert torch.equal(a.q.table, b.q.table)
    assert torch.equal(a.quantizer.table, b.quantizer.table)
    assert torch.equal(a.quantizer.boxes, b.quantizer.boxes)
    assert torch.equal(a.quantizer.fail, b.quantizer.fail)
    assert torch.equal(a.quantizer.succeed, b.quantizer.succeed)


def assert_same_state(a, b, path="state"):
    """Recursive exact equality of two (nested) state dicts."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_same_state(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), path
    else:
        assert a == b, path


@pytest.mark.parametrize(
    "batch, agent",
    [((), {}), ((), {"trace": "replacing"}), ((), {"loop_as_failure": True}), ((), {"greedy_prob": 1.0}),
     ((1,), {}), ((), {"n_x": 320}), ((), {"split": False, "loop_window": None}), ((), {"alpha_visits": 10})],
)  # fmt: skip
def test_one_robot_fast_path_equals_the_tensor_path(monkeypatch, batch, agent):
    """One CPU robot runs the loop on Python numbers: bit for bit the tensor loop's results."""
    fast = trainer(batch, **agent)
    assert _single_robot.eligible(fast)
    fast_records = fast.run(frames=1500)
    monkeypatch.setattr(_single_robot, "eligible", lambda trainer: False)
    slow = trainer(batch, **agent)
    slow_records = slow.run(frames=1500)
    splits = agent.get("split", True)
    assert (fast.quantizer.num_cells > fast.quantizer.initial_cells) == splits
    assert (fast.trigger.loop_triggers > 0) == splits
    assert fast_records == slow_records
    same_learning(fast, slow)
    # Everything else too: traces (with their capacity), loop history, counters, env and RNG.
    assert_same_state(fast.state_dict(), slow.state_dict())


def test_fast_path_fills_the_replay_buffer_like_the_tensor_path(monkeypatch):
    buffers = []
    for fast in (True, False):
        if not fast:
            monkeypatch.setattr(_single_robot, "eligible", lambda trainer: False)
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
        t = OnlineTrainer(StereoNavEnv(seed=2), replay_buffer=buffer)
        t.run(frames=300)
        buffers.append(buffer[:])
    fast_data, slow_data = buffers
    assert len(fast_data) == 300
    assert set(fast_data.keys(True, True)) == set(slow_data.keys(True, True))
    for key in slow_data.keys(True, True):
        assert torch.equal(fast_data[key], slow_data[key]), key


def test_learning_needs_no_column_features():
    """The learner reads physical_state only: the lean env learns exactly the same."""
    full = OnlineTrainer(StereoNavEnv(seed=4))
    lean = OnlineTrainer(StereoNavEnv(seed=4, column_features=False))
    assert full.run(frames=1000) == lean.run(frames=1000)
    same_learning(full, lean)


@pytest.mark.parametrize("batch", [(), (8,)])
def test_same_seed_identical_q_and_map(batch):
    first, second = trainer(batch), trainer(batch)
    first.run(frames=1200)
    second.run(frames=1200)
    same_learning(first, second)
    assert first.quantizer.num_cells > 70  # the run did split
    other = trainer(batch, seed=1)
    other.run(frames=1200)
    assert not torch.equal(other.q.table[:70], first.q.table[:70])


@pytest.mark.parametrize("batch", [(), (4,)])
def test_resume_equals_uninterrupted(tmp_path, batch):
    straight = trainer(batch)
    straight.run(frames=1600)
    interrupted = trainer(batch)
    interrupted.run(frames=800)
    path = tmp_path / "ckpt.pt"
    save_checkpoint(interrupted, path)
    resumed = trainer(batch, seed=123)  # its own seed is overwritten by the checkpoint
    load_checkpoint(resumed, path)
    resumed.run(frames=800)
    same_learning(straight, resumed)
    assert resumed.frames == straight.frames and resumed.episodes == straight.episodes


def test_bad_checkpoints_are_clear_errors(tmp_path):
    t = trainer()
    t.run(frames=100)
    good = tmp_path / "good.pt"
    save_checkpoint(t, good)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        load_checkpoint(trainer(), garbage)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        load_checkpoint(trainer(), truncated)
    with pytest.raises(ValueError, match="agent"):
        load_checkpoint(trainer(alpha=0.3), good)
    with pytest.raises(ValueError, match="agent"):
        load_checkpoint(trainer(alpha_visits=10), good)
    # A checkpoint written before alpha_visits existed (no such entries) loads as the default.
    old = torch.load(good, weights_only=True)
    del old["agent"]["alpha_visits"], old["learner"]["alpha_visits"]
    torch.save(old, tmp_path / "old.pt")
    resumed = trainer()
    load_checkpoint(resumed, tmp_path / "old.pt")
    assert torch.equal(resumed.q.table, t.q.table) and resumed.frames == t.frames
    with pytest.raises(ValueError, match="sim_state|checkpoint"):
        load_checkpoint(trainer((2,)), good)

    class Evil:
        def __reduce__(self):
            return (print, ("code ran",))

    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps({"format": Evil()}))
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        load_checkpoint(trainer(), evil)


def test_a_short_run_clearly_beats_the_untrained_policy():
    t = trainer()
    starts = evaluation_starts(t.base_env.config, n=50, seed=7)
    untrained = evaluate(t.base_env.config, t.quantizer, TabularQ(70, 5), starts)
    t.run(episodes=50)
    oracle = torch.full((50,), untrained["oracle_mean_steps"])  # the same starts: reuse it
    learned = evaluate(t.base_env.config, t.quantizer, t.q, starts, oracle_steps=oracle)
    assert learned["mean_steps"] < 0.5 * untrained["mean_steps"]
    assert learned["success_rate"] >= untrained["success_rate"]
    assert untrained["oracle_mean_steps"] > 4  # the oracle on these starts


def test_logger_and_replay_buffer(tmp_path):
    logger = CSVLogger(exp_name="t", log_dir=str(tmp_path))
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000))
    t = OnlineTrainer(StereoNavEnv(batch_size=[2], seed=0), logger=logger, replay_buffer=buffer)
    records = t.run(episodes=4)
    assert len(records) == 4 and len(buffer) == t.frames
    sample = buffer.sample(16)
    assert set(sample["next", "reward"].unique().tolist()) <= {-1000.0, 0.0, 1000.0}
    steps_file = next(tmp_path.rglob("train/episode_steps.csv"))
    logged = [float(line.split(",")[1]) for line in steps_file.read_text().splitlines() if line]
    assert logged == [float(r["steps"]) for r in records]
    assert all(r["steps"] >= 1 for r in records)


def test_learning_from_pixels_equals_learning_from_analytic_features():
    from torchrl_stereonav.transforms import TargetDetector

    analytic = OnlineTrainer(StereoNavEnv(batch_size=[2], seed=5))
    vision = OnlineTrainer(StereoNavEnv(batch_size=[2], seed=5, from_pixels=True),
                           observation_transform=TargetDetector())  # fmt: skip
    analytic.run(frames=400)
    vision.run(frames=400)
    same_learning(analytic, vision)
    assert analytic.quantizer.num_cells > 70 and analytic.episodes == vision.episodes


def test_the_same_loop_learns_with_a_network_in_place_of_the_table():
    from tensordict.nn import TensorDictModule
    from torch import nn

    torch.manual_seed(0)

    class Features(nn.Module):
        def forward(self, physical_state):
            return torch.stack((physical_state[..., 0] / 160.0 - 1, physical_state[..., 1] / 32.0), -1).double()

    net = nn.Sequential(Features(), nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 5)).double()
    q = TensorDictModule(net, in_keys=["physical_state"], out_keys=["action_value"])
    before = [p.detach().clone() for p in net.parameters()]
    t = OnlineTrainer(StereoNavEnv(seed=0), AgentConfig(alpha=1e-6), q_module=q)
    records = t.run(frames=150)
    assert t.trigger is None and t.quantizer.num_cells == 70  # nothing to split
    after = list(net.parameters())
    assert any(not torch.equal(b, a) for b, a in zip(before, after))
    assert all(torch.isfinite(a).all() for a in after)
    assert t.frames == 150 and all(r["splits"] == 0 for r in records)


def test_run_arguments():
    t = trainer()
    with pytest.raises(ValueError, match="exactly one"):
        t.run()
    with pytest.raises(ValueError, match="exactly one"):
        t.run(episodes=1, frames=1)
