"""The TorchRL conventions users rely on: picklable policies, exploration types, losses on the
table, replay buffers that follow splits, loggers, InitTracker, batched envs."""

from __future__ import annotations

import copy
import functools
import json
import pickle
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Categorical, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss

from helpers import run_recipe
from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.statemap import SplitTrigger
from torchrl_stereonav.tabular import PaperExploration, QLambdaLoss, TabularQ, WatkinsQLambda
from torchrl_stereonav.training import OnlineTrainer
from torchrl_stereonav.transforms import CellLookup, HybridStateQuantizer, StateIndexRelookup


def values(seed=0, shape=(2, 3, 5)):
    return torch.randn(shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def act(rule, v):
    return rule(TensorDict({"action_value": v.clone()}, list(v.shape[:-1])))


def test_the_exploration_rule_pickles_and_deep_copies_with_its_streams():
    rule = PaperExploration(seeds=[3, 4])
    act(rule, values(1))  # advance the streams
    for twin in (pickle.loads(pickle.dumps(rule)), copy.deepcopy(rule)):
        assert torch.equal(act(twin, values(2))["action"], act(copy.deepcopy(rule), values(2))["action"])
    one = PaperExploration(generator=torch.Generator().manual_seed(5))
    assert torch.equal(act(pickle.loads(pickle.dumps(one)), values(3, (4, 5)))["action"],
                       act(one, values(3, (4, 5)))["action"])  # fmt: skip


def test_set_seed_restarts_the_streams():
    rule = PaperExploration(seeds=[3, 4])
    first = act(rule, values(1))["action"]
    act(rule, values(1))
    rule.set_seed([3, 4])
    assert torch.equal(act(rule, values(1))["action"], first)
    rule.set_seed(3)  # an int: run r gets 3 + r
    assert torch.equal(act(rule, values(1))["action"], first)
    with pytest.raises(ValueError, match="seeds must be 2 ints"):
        rule.set_seed([1])


def quantized_env():  # module level: the workers are spawned and unpickle it
    return TransformedEnv(StereoNavEnv(seed=0, max_episode_steps=20), HybridStateQuantizer(10, 7))


def test_a_multi_process_collector_runs_the_table_policy():
    from torchrl.collectors import MultiSyncCollector

    make_env = quantized_env
    policy = TensorDictSequential(TabularQ(4096, 5), PaperExploration(generator=torch.Generator().manual_seed(0)))
    collector = MultiSyncCollector([make_env, make_env], policy, frames_per_batch=20, total_frames=40,
                                   cat_results="stack")  # fmt: skip
    try:
        batches = [batch for batch in collector]
    finally:
        collector.shutdown()
    assert sum(b.numel() for b in batches) == 40
    assert all(((b["action"] >= 0) & (b["action"] < 5)).all() for b in batches)
    assert all((b["state_index"] < 70).all() for b in batches)


def test_deterministic_exploration_is_greedy_least_bad_and_draws_nothing():
    rule = PaperExploration(seeds=[0, 1], greedy_prob=0.5)
    v = torch.tensor([[[1.0, 3.0, 3.0, -1.0, 0.0]], [[-2.0, -1.0, -1.0, -5.0, -3.0]]], dtype=torch.float64)
    state = rule.counters.clone()
    for kind in (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN):
        with set_exploration_type(kind):
            out = act(rule, v)
        assert out["action"].tolist() == [[1], [1]]  # ties to the lowest index; least bad when ambiguous
        assert out["ambiguous"].tolist() == [[False], [True]]
    assert torch.equal(rule.counters, state)  # nothing drawn
    with set_exploration_type(ExplorationType.RANDOM):  # what collectors set: the training rule
        explored = torch.stack([act(rule, v)["action"] for _ in range(50)])
    assert len(explored[:, 0].unique()) > 1


def test_dqn_loss_trains_the_table_and_the_watkins_learner_still_updates_it():
    q = TabularQ(70, 5, trainable=True)
    spec = Categorical(5)
    loss = DQNLoss(QValueActor(q, in_keys=["state_index"], spec=spec), action_space=spec, delay_value=True)
    loss.make_value_estimator(gamma=0.9)
    optimiser = torch.optim.SGD(loss.parameters(), lr=0.5)
    assert any(p is q.table for p in loss.parameters())
    batch = TensorDict({"state_index": torch.tensor([3, 4]), "action": torch.tensor([1, 2]),
                        "next": {"state_index": torch.tensor([4, 5]), "reward": torch.tensor([[0.0], [1.0]]),
                                 "done": torch.tensor([[False], [True]]),
                                 "terminated": torch.tensor([[False], [True]])}}, [2])  # fmt: skip
    for _ in range(3):
        optimiser.zero_grad()
        loss(batch)["loss"].backward()
        optimiser.step()
    assert float(q.table[4, 2]) > 0.5  # towards the terminal reward 1
    learner = WatkinsQLambda(q, alpha=0.5, gamma=0.9, lam=0.0)
    step = TensorDict({"state_index": torch.tensor([7]), "action": torch.tensor([0]),
                       "next": {"state_index": torch.tensor([8]), "action": torch.tensor([0]),
                                "reward": torch.tensor([[-1000.0]]), "done": torch.tensor([[False]]),
                                "terminated": torch.tensor([[False]])}}, [1])  # fmt: skip
    learner.update(step)
    assert float(q.table[7, 0]) == -500.0 and q.table.requires_grad


def test_replayed_cells_follow_the_splits():
    for batch, seed in (([2], 0), ([2, 2], [0, 1])):
        raw = TensorDictReplayBuffer(storage=LazyTensorStorage(20_000), batch_size=256)
        trainer = OnlineTrainer(StereoNavEnv(batch_size=batch, seed=seed), replay_buffer=raw)
        trainer.run(frames=3000)
        assert int(trainer.trigger.splits.sum()) > 10
        stored = raw.storage[: len(raw)]
        relookup = StateIndexRelookup(trainer.quantizer)
        fresh = relookup(stored.clone())
        assert (fresh["state_index"] != stored["state_index"]).float().mean() > 0.05  # stale before
        replay = TensorDictReplayBuffer(storage=LazyTensorStorage(20_000), batch_size=512, transform=relookup)
        replay.extend(stored)
        sample = replay.sample()
        runs = sample.get("run", None)
        for prefix in ((), ("next",)):
            physical = sample[(*prefix, "physical_state")]
            if runs is None:
                expected = trainer.quantizer.lookup(physical)
            else:
                expected = torch.stack([trainer.quantizer.lookup(p.expand(2, 1, 2))[int(r), 0]
                                        for p, r in zip(physical, runs)])  # fmt: skip
            assert torch.equal(sample[(*prefix, "state_index")], expected)


def _torchrl_extension_loads() -> bool:
    import importlib

    try:
        importlib.import_module("torchrl._torchrl")  # the C++ segment trees of the prioritized sampler
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _torchrl_extension_loads(),
                    reason="torchrl's C++ extension does not load against this torch (docs/torchrl.md, "
                           "'Prioritized replay': torchrl 0.14.1 needs torch 2.14)")  # fmt: skip
def test_a_prioritized_buffer_samples_by_priority_and_relooks_up_cells():
    from torchrl.data import TensorDictPrioritizedReplayBuffer

    buffer = TensorDictPrioritizedReplayBuffer(alpha=1.0, beta=0.5, priority_key="td_error",
                                               storage=LazyTensorStorage(20_000), batch_size=256)  # fmt: skip
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[2], seed=0), replay_buffer=buffer)
    trainer.run(frames=3000)
    assert int(trainer.trigger.splits.sum()) > 10 and len(buffer) == 3000
    buffer.append_transform(StateIndexRelookup(trainer.quantizer))
    sample = buffer.sample()
    for prefix in ((), ("next",)):
        assert torch.equal(sample[(*prefix, "state_index")], trainer.quantizer.lookup(sample[(*prefix, "physical_state")]))
    # every stored row gets priority 1e-6 except row 7 (priority 1): alpha 1 samples it ~all the time
    everything = buffer[torch.arange(len(buffer))]
    everything.set("td_error", torch.full((len(buffer),), 1e-6))
    everything["td_error"][7] = 1.0
    buffer.update_tensordict_priority(everything)
    picked = buffer.sample()["index"]
    assert (picked == 7).float().mean() > 0.9


def test_loggers_come_from_torchrl_get_logger(tmp_path, capsys):
    args = ["--seeds", "0", "--episodes", "2", "--eval.starts", "2", "--env.max_episode_steps", "30", "--no-progress",
            "--no-figures"]  # fmt: skip
    with pytest.raises(SystemExit) as refused:  # a refused option: exit code 2, as tyro's
        run_recipe("state_map.py", "--out", str(tmp_path / "a"), "--logger", "nonsense", *args)
    assert refused.value.code == 2 and "--logger must be one of" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    if __import__("importlib").util.find_spec("tensorboard") is None:
        with pytest.raises(SystemExit) as refused:
            run_recipe("state_map.py", "--out", str(tmp_path / "b"), "--logger", "tensorboard", *args)
        assert refused.value.code == 2 and "pip install tensorboard" in capsys.readouterr().err
        assert not (tmp_path / "b").exists()
    run_recipe("state_map.py", "--out", str(tmp_path / "c"), "--logger", "csv", *args)
    assert any((tmp_path / "c").rglob("episode_steps.csv"))
    assert json.loads((tmp_path / "c" / "config.json").read_text())["logger"] == "csv"


def test_the_csv_logger_writes_torchrls_csv_logger_files_in_batches(tmp_path, monkeypatch):
    from torchrl.record.loggers import CSVLogger

    from torchrl_stereonav import loggers
    from torchrl_stereonav.cli import start_logger

    ours, theirs = start_logger("csv", tmp_path / "ours", "exp"), CSVLogger("exp", log_dir=str(tmp_path / "theirs"))
    assert isinstance(ours, CSVLogger) and isinstance(ours, loggers.BufferedCSVLogger)
    calls = [("seed3/train/episode_steps", 17, 17), ("eval/spl", 0.625, None), ("seed3/train/episode_steps", 9.5, 26),
             ("eval/spl", 1e-7, None), ("seed10/map/num_cells", 72, 26)]  # fmt: skip
    for name, value, step in calls:
        ours.log_scalar(name, value, step=step)
        theirs.log_scalar(name, value, step=step)

    def files(root):
        return {str(p.relative_to(root)): p.read_text() for p in sorted(root.rglob("*.csv"))}

    assert files(tmp_path / "ours") == {}  # not yet written
    assert ours.state_dict()["local"] == theirs.state_dict()["local"]  # the scalars so far, TorchRL's checkpoint state
    ours.flush()
    written = files(tmp_path / "ours")
    assert written == files(tmp_path / "theirs") and written["exp/scalars/eval/spl.csv"] == "0,0.625\n1,1e-07\n"
    monkeypatch.setattr(loggers, "_FLUSH_SECONDS", 0.0)  # a second after the last write: written as it comes
    ours.log_scalar("eval/spl", 0.5, step=2)
    assert (tmp_path / "ours/exp/scalars/eval/spl.csv").read_text().endswith("2,0.5\n")


def test_the_csv_loggers_points_are_compact_and_its_state_is_torchrls(tmp_path):
    """The in-memory points are two arrays a name; the state_dict is CSVLogger's lists of
    tuples (float steps too), and loads back into a logger that goes on as TorchRL's."""
    from array import array

    from torchrl.record.loggers import CSVLogger

    from torchrl_stereonav.cli import start_logger

    ours, theirs = start_logger("csv", tmp_path / "ours", "exp"), CSVLogger("exp", log_dir=str(tmp_path / "theirs"))
    for logger in (ours, theirs):
        logger.log_scalar("a", 1, step=2**40)
        logger.log_scalar("b", 0.5, step=3)
        logger.log_scalar("b", 2.5, step=4.5)  # a float step: the steps become a list
    points = ours.experiment.scalars
    assert isinstance(points["a"].steps, array) and isinstance(points["b"].steps, list)
    assert list(points["b"]) == [(3, 0.5), (4.5, 2.5)] and points["a"][0] == (2**40, 1.0) and len(points["b"]) == 2
    state = ours.state_dict()["local"]
    assert state == theirs.state_dict()["local"] and type(state["scalars"]["a"]) is list
    again = start_logger("csv", tmp_path / "again", "exp")
    again.load_state_dict(ours.state_dict())
    for logger in (again, theirs):
        logger.log_scalar("a", 7.0)  # step None: the number of points so far
    assert again.state_dict()["local"] == theirs.state_dict()["local"]
    assert list(again.experiment.scalars["a"]) == [(2**40, 1.0), (1, 7.0)]


def test_a_logger_that_cannot_start_writes_nothing_and_blocks_no_rerun(tmp_path, monkeypatch, capsys):
    import torchrl.record.loggers as loggers

    def no_api_key(kind, logger_name, experiment_name, **kwargs):  # as wandb.init fails without a key
        (Path(logger_name) / "wandb").mkdir(parents=True)
        (Path(logger_name) / "wandb" / "debug.log").write_text("...")
        raise RuntimeError("api_key not configured (no-tty). call wandb.login(key=[your_api_key])\nmore lines")

    monkeypatch.setattr(loggers, "get_logger", no_api_key)
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: object())  # "wandb is installed"
    args = ["--seeds", "0", "--episodes", "2", "--eval.starts", "2", "--env.max_episode_steps", "30", "--no-progress",
            "--no-figures"]  # fmt: skip
    fresh, kept = tmp_path / "fresh", tmp_path / "kept"
    for out in (fresh, kept):
        with pytest.raises(SystemExit) as stopped:
            run_recipe("state_map.py", "--out", str(out), "--logger", "wandb", *args)
        assert str(stopped.value) == (f"error: --logger wandb could not start (RuntimeError: api_key not configured "
                                      f"(no-tty). call wandb.login(key=[your_api_key])); nothing was written to {out}")  # fmt: skip
        kept.mkdir(exist_ok=True)
    assert not fresh.exists() and list(kept.iterdir()) == []  # nothing left, so a rerun is not refused
    monkeypatch.undo()
    run_recipe("state_map.py", "--out", str(fresh), "--logger", "csv", *args)
    assert json.loads((fresh / "status.json").read_text())["complete"]


def test_batched_torchrl_envs_are_refused_with_what_to_use():
    with pytest.raises(TypeError, match=r"StereoNavEnv \(batch \(\), \[B\] or \[R, B\]\).*SerialEnv"):
        OnlineTrainer(SerialEnv(2, lambda: StereoNavEnv(seed=0)))


def test_collector_workers_follow_the_learners_splits():
    from torchrl.collectors import MultiSyncCollector

    trainer = OnlineTrainer(StereoNavEnv(seed=0))
    trainer.run(frames=1500)
    policy = TensorDictSequential(CellLookup(trainer.quantizer), trainer.q,
                                  PaperExploration(generator=torch.Generator().manual_seed(0)))  # fmt: skip
    # The bare env (the policy maps): two workers of two robots each, distinct seeds.
    workers = [functools.partial(StereoNavEnv, batch_size=[2], seed=s, max_episode_steps=60) for s in (0, 1)]
    collector = MultiSyncCollector(workers, policy, frames_per_batch=200, total_frames=1600,
                                   cat_results="stack")  # fmt: skip
    try:
        batches = iter(collector)
        next(batches)
        cells_before = trainer.quantizer.num_cells
        trainer.run(frames=3000)  # more splits in the learner's map, after the workers started
        assert trainer.quantizer.num_cells > cells_before
        collector.update_policy_weights_()
        next(batches)  # may still hold steps taken before the update
        later = [next(batches) for _ in range(5)]
    finally:
        collector.shutdown()
    for batch in later:  # every step after the update looks its cell up in the learner's new map
        assert torch.equal(batch["state_index"], trainer.quantizer.lookup(batch["physical_state"]))
    # and the robots reach cells that the workers only know from the update
    assert any(bool((batch["state_index"] >= cells_before).any()) for batch in later)
    # The stacked batches ([workers, robots, T]) train Q(lambda) through the loss as
    # 2 x 2 robots: each row runs on from the previous batch (the loss checks the
    # trajectory ids), and the same batches as [4, T] give the same table.
    assert later[0].batch_size == (2, 2, 50)
    assert not torch.equal(later[0]["start_pose"][0], later[0]["start_pose"][1])  # distinct workers
    tables = []
    for layout in ("stacked", "flat"):
        q = copy.deepcopy(trainer.q)
        quantizer = copy.deepcopy(trainer.quantizer)
        learner = WatkinsQLambda(q)
        loss = QLambdaLoss(learner, trigger=SplitTrigger(quantizer, [q, learner]))
        feed = later if layout == "stacked" else [batch.reshape(4, 50) for batch in later]
        assert [int(loss(batch)["steps"]) for batch in feed] == [4 * 49] + [4 * 50] * 4
        assert learner.updates == 5 * 50 - 1
        tables.append((q.table.detach().clone(), quantizer.num_cells))
    assert torch.equal(tables[0][0], tables[1][0]) and tables[0][1] == tables[1][1]
    assert not torch.equal(tables[0][0], trainer.q.table)  # it learned


# ----------------------------------------------------------------------------- ground truth
def test_episode_ground_truth_is_state_and_output_and_the_current_pose_only_on_request():
    from torchrl.envs.utils import check_env_specs

    env = StereoNavEnv(batch_size=[4], seed=0, max_episode_steps=3)
    check_env_specs(StereoNavEnv(batch_size=[4], seed=0))
    # The camera's observations, plus the episode's start and target (TorchRL's Pendulum
    # pattern: in the state spec too, so set-state resets reach the env through wrappers).
    observed = set(env.observation_spec.keys())
    assert observed == {"x_left", "x_right", "pseudo_disparity", "disparity", "physical_state", "lost",
                        "start_pose", "target_position"}  # fmt: skip
    assert set(env.state_spec.keys()) == {"start_pose", "target_position"}
    # Constant within an episode, fresh after each auto-reset (every 3 steps here), equal to
    # the env's own ground truth; the current pose is never emitted by default.
    rollout = env.rollout(7, break_when_any_done=False)
    assert "pose" not in rollout.keys() and "pose" not in rollout["next"].keys()
    start = rollout["start_pose"]
    assert torch.equal(rollout["next", "start_pose"][:, :2], start[:, :2])
    assert torch.equal(start[:, 1], start[:, 0]) and torch.equal(start[:, 2], start[:, 0])
    assert torch.equal(start[:, 5], start[:, 3]) and not (start[:, 3] == start[:, 0]).all(-1).any()
    assert not (start[:, 6] == start[:, 3]).all(-1).any()
    assert torch.equal(env.reset(TensorDict({"_reset": torch.zeros(4, 1, dtype=torch.bool)}, [4]))["start_pose"],
                       start[:, 6])  # fmt: skip
    assert torch.equal(rollout["target_position"][:, -1], env.target_position)


def test_privileged_observations_add_the_current_pose():
    from torchrl.envs.utils import check_env_specs

    check_env_specs(StereoNavEnv(batch_size=[2], seed=0, privileged_observations=True))
    env = StereoNavEnv(batch_size=[2], seed=0, privileged_observations=True)
    assert "pose" in env.observation_spec.keys()
    plain = StereoNavEnv(batch_size=[2], seed=0)
    generator = torch.Generator().manual_seed(0)
    actions = torch.randint(0, 5, (6, 2), generator=generator)
    td, other = env.reset(), plain.reset()
    for action in actions:
        td, other = env.step(td.set("action", action)), plain.step(other.set("action", action))
        assert torch.equal(td["next", "pose"], env.pose) and torch.equal(env.pose, plain.pose)
        # The same simulation either way: only the entries differ.
        assert torch.equal(td["next", "physical_state"], other["next", "physical_state"])
        td, other = env.step_mdp(td), plain.step_mdp(other)


def test_given_starts_name_their_key():
    env = StereoNavEnv(seed=0)
    start = torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)
    assert env.reset(TensorDict({"start_pose": start}), set_state=True)["physical_state"].tolist() == [162, 5]
    with pytest.raises(ValueError, match="'pose' is the current pose.*'start_pose'"):
        env.reset(TensorDict({"pose": start}), set_state=True)
    with pytest.raises(ValueError, match="needs|restarts robots from a given 'start_pose'"):
        TransformedEnv(StereoNavEnv(seed=0)).reset(TensorDict({"pose": start}), set_state=True)


def test_the_oracle_policy_asks_for_the_privileged_pose():
    from torchrl_stereonav.oracle import OraclePolicy

    with pytest.raises(ValueError, match="privileged_observations=True"):
        StereoNavEnv(seed=0).rollout(3, OraclePolicy(StereoNavEnv().config))
    td = StereoNavEnv(seed=0, privileged_observations=True).rollout(50, OraclePolicy(StereoNavEnv().config))
    assert bool(td["next", "terminated"][-1]) and not bool(td["next", "lost"].any())


def test_log_records_writes_the_csv_files_one_log_scalar_at_a_time_would(tmp_path):
    from torchrl.record.loggers import CSVLogger

    from torchrl_stereonav.cli import start_logger
    from torchrl_stereonav.training.state import log_records

    trainer = OnlineTrainer(StereoNavEnv(batch_size=[3, 1], seed=[4, 5, 6], max_episode_steps=40))
    records = trainer.run(episodes=6)
    ours, theirs = start_logger("csv", tmp_path / "ours", "exp"), CSVLogger("exp", log_dir=str(tmp_path / "theirs"))
    log_records(ours, records, runs=True)  # each name's points in one log_scalars call
    log_records(theirs, records, runs=True)  # TorchRL's logger: one log_scalar a point
    ours.flush()

    def files(root):
        return {str(p.relative_to(root)): p.read_text() for p in sorted(root.rglob("*.csv"))}

    written = files(tmp_path / "ours")
    assert written == files(tmp_path / "theirs") and len(written) == 3 * 5
    assert ours.state_dict()["local"] == theirs.state_dict()["local"]
    steps = written["exp/scalars/seed5/train/episode_steps.csv"].splitlines()
    mine = records[records["seed"] == 5]
    assert [line.split(",") for line in steps] == [[str(frame), str(float(n))] for frame, n in
                                                   zip(mine["frame"].tolist(), mine["steps"].tolist())]  # fmt: skip
    assert len(steps) == 6
