"""The online loop: determinism, exact resume, checkpoint safety, learning, logging."""

from __future__ import annotations

import copy
import dataclasses
import pickle
import re

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.record.loggers.csv import CSVLogger

from helpers import OPTIONS, assert_same_state, same_records
from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.config import BEST_STATIC
from torchrl_stereonav.envs import StereoNavConfig
from torchrl_stereonav.transforms import HybridStateQuantizer
from torchrl_stereonav.tabular import PaperExploration, TabularQ
from torchrl_stereonav.training import (
    RECORD_KEYS,
    AgentConfig,
    OnlineTrainer,
    concat_runs,
    empty_records,
    evaluate,
    evaluation_starts,
    load_checkpoint,
    oracle_actions,
    records_from_tensors,
    records_to_tensors,
    replay,
    save_checkpoint,
    select_run,
    sort_records,
)


def trainer(batch=(), seed=0, **agent) -> OnlineTrainer:
    return OnlineTrainer(StereoNavEnv(batch_size=batch, seed=seed), AgentConfig(**agent))


def run_view(t: OnlineTrainer, run: int = 0) -> dict:
    """One run's learnt state: Q table, map, experience lists, counters."""
    values = t.q.values[run]
    cells = t.quantizer.map
    return {
        "q": values,
        "table": cells.table[run],
        "boxes": cells.run_boxes(run),
        "fail": cells.fail[run],
        "succeed": cells.succeed[run],
        "splits": int(t.trigger.splits[run]),
        "loops": int(t.trigger.loop_triggers[run]),
        "ambiguous": int(t.trigger.ambiguous_triggers[run]),
    }


def same_learning(a: OnlineTrainer, b: OnlineTrainer, run_a: int = 0, run_b: int = 0) -> None:
    assert_same_state(run_view(a, run_a), run_view(b, run_b))


def of_run(records, run):
    """Run ``run``'s records without their ``run`` column (a run alone is run 0)."""
    return records[records["run"] == run].exclude("run")


@pytest.mark.parametrize("robots", [1, 2])
def test_run_r_of_a_batch_equals_the_same_seed_alone(robots):
    """R = 4 runs of seeds (3, 0, 7, 1) as one batch: each is bit for bit its seed trained
    alone (table, map, lists, trigger counters, episode records and greedy tests)."""
    seeds = [3, 0, 7, 1]
    batch = OnlineTrainer(StereoNavEnv(batch_size=[4, robots], seed=seeds))
    records = batch.run(episodes=6)
    starts = evaluation_starts(batch.base_env.config, n=12, seed=11)
    oracle = torch.full((12,), 7)
    tests = evaluate(batch.base_env.config, batch.quantizer, batch.q, starts, oracle_steps=oracle)
    assert len(tests) == 4
    for r, seed in enumerate(seeds):
        alone = OnlineTrainer(StereoNavEnv(batch_size=[robots], seed=seed))
        alone_records = alone.run(episodes=6)
        same_learning(batch, alone, r, 0)
        assert same_records(of_run(records, r), of_run(alone_records, 0))
        assert tests[r] == evaluate(alone.base_env.config, alone.quantizer, alone.q, starts, oracle_steps=oracle)
    assert batch.quantizer.num_cells != [70] * 4  # they did split
    assert len({tuple(view["q"].flatten().tolist()) for view in map(lambda r: run_view(batch, r), range(4))}) == 4


@pytest.mark.parametrize("batch", [(), (4,), (2, 2)])
def test_same_seed_identical_q_and_map(batch):
    seed = [0, 1] if len(batch) == 2 else 0
    first, second = trainer(batch, seed), trainer(batch, seed)
    first.run(frames=1200)
    second.run(frames=1200)
    same_learning(first, second)
    assert first.quantizer.map.run_cells(0) > 70  # the run did split
    other = trainer(batch, seed=[5, 6] if len(batch) == 2 else 1)
    other.run(frames=1200)
    assert not torch.equal(other.q.values[0, :70], first.q.values[0, :70])


@pytest.mark.parametrize("agent", OPTIONS)
def test_resume_equals_uninterrupted_for_every_option(tmp_path, agent):
    assert {k for option in OPTIONS for k in option} == {f.name for f in dataclasses.fields(AgentConfig)}
    straight = trainer((2, 1), [0, 1], **agent)
    straight_records = straight.run(episodes=8)
    interrupted = trainer((2, 1), [0, 1], **agent)
    first = interrupted.run(episodes=3)
    path = tmp_path / "ckpt.pt"
    save_checkpoint(interrupted, path)
    resumed = trainer((2, 1), [0, 1], **agent)
    load_checkpoint(resumed, path)
    second = resumed.run(episodes=5)
    assert_same_state(straight.state_dict(), resumed.state_dict())
    for run in (0, 1):  # the runs' records interleave differently when one waits for the other
        assert same_records(of_run(torch.cat([first, second]), run), of_run(straight_records, run))


def test_a_run_checkpoint_continues_alone_as_in_the_batch(tmp_path):
    batch = trainer((3, 2), [4, 8, 1], alpha_visits=5)
    batch.run(episodes=4)
    save_checkpoint(batch, tmp_path / "seed8.pt", run=1)
    alone = trainer((1, 2), [8], alpha_visits=5)
    load_checkpoint(alone, tmp_path / "seed8.pt")
    same_learning(batch, alone, 1, 0)
    later = batch.run(episodes=3)
    alone_later = alone.run(episodes=3)
    same_learning(batch, alone, 1, 0)
    assert same_records(of_run(later, 1), of_run(alone_later, 0))
    assert_same_state(batch.run_state_dict(1), alone.state_dict())
    with pytest.raises(ValueError, match="seeds"):
        load_checkpoint(trainer((1, 2), [4], alpha_visits=5), tmp_path / "seed8.pt")


@pytest.mark.parametrize("agent", OPTIONS)
def test_runs_split_apart_and_joined_continue_as_one_batch(agent):
    """concat_runs inverts select_run, and runs taken apart into smaller batches, trained
    on and joined again, equal the batch that never parted (every option)."""
    seeds = [4, 8, 1]
    whole = trainer((3, 2), seeds, **agent)
    whole.run(episodes=1)
    state = whole.state_dict()
    assert_same_state(concat_runs([select_run(state, r) for r in range(3)]), state)
    first = trainer((1, 2), [4], **agent)
    first.load_state_dict(select_run(state, 0))
    rest = trainer((2, 2), [8, 1], **agent)
    rest.load_state_dict(concat_runs([select_run(state, 1), select_run(state, 2)]))
    whole.run(episodes=2)
    first.run(episodes=2)
    rest.run(episodes=2)
    joined = trainer((3, 2), seeds, **agent)
    joined.load_state_dict(concat_runs([first.state_dict(), rest.state_dict()]))
    assert_same_state(joined.state_dict(), whole.state_dict())
    assert same_records(whole.run(episodes=1), joined.run(episodes=1))


@pytest.mark.parametrize("agent", [{}, {"alpha_visits": 10}, {"split_visits": 30}])
def test_runs_that_have_not_stepped_join_runs_that_have(agent):
    """A run that never stepped holds no traces, visit counts or loop windows: joined with
    one that did, it gets them empty, and the batch goes on as the runs would alone."""
    fresh, stepped = trainer((1, 2), [3], **agent), trainer((1, 2), [5], **agent)
    stepped.run(episodes=1)
    state = concat_runs([fresh.state_dict(), stepped.state_dict()])
    assert state["learner"]["robots"] == 4 and state["learner"]["length"][:2].tolist() == [0, 0]
    joined = trainer((2, 2), [3, 5], **agent)
    joined.load_state_dict(state)
    joined.run(episodes=2)
    fresh.run(episodes=2)
    stepped.run(episodes=2)
    assert_same_state(joined.state_dict(), concat_runs([fresh.state_dict(), stepped.state_dict()]))
    both_fresh = concat_runs([trainer((1, 2), [3]).state_dict(), trainer((1, 2), [5]).state_dict()])
    assert both_fresh["learner"]["robots"] == 0 and "index" not in both_fresh["learner"]


def test_loaded_leftovers_past_the_traces_change_nothing():
    """Only the first ``length`` slots of a robot's trace are live: a checkpoint's leftovers
    past them are read as nothing."""
    t = trainer((64,), 0)
    t.run(frames=3000)
    state = t.state_dict()
    noisy = copy.deepcopy(state)
    traces = noisy["learner"]
    leftovers = torch.arange(traces["value"].shape[1]) >= traces["length"].unsqueeze(-1)
    assert bool(leftovers.any())
    traces["value"] = torch.where(leftovers, 0.5, traces["value"])
    other = trainer((64,), 0)
    other.load_state_dict(noisy)
    assert same_records(other.run(frames=2000), t.run(frames=2000))
    assert_same_state(other.state_dict(), t.state_dict())


def test_concat_runs_refuses_states_that_do_not_join():
    a, b = trainer((1, 1), [0]), trainer((1, 2), [1])
    with pytest.raises(ValueError, match="one B"):
        concat_runs([a.state_dict(), b.state_dict()])
    with pytest.raises(ValueError, match="agent"):
        concat_runs([a.state_dict(), trainer((1, 1), [1], lam=0.0).state_dict()])
    with pytest.raises(ValueError, match="non-empty list"):
        concat_runs([])


def test_chunked_runs_equal_an_uninterrupted_one_at_b64():
    straight = trainer((64,), 0)
    straight_records = straight.run(episodes=300)
    chunked = trainer((64,), 0)
    records = torch.cat([chunked.run(episodes=118), chunked.run(episodes=182)])
    assert same_records(records, straight_records) and len(records) >= 300
    assert_same_state(chunked.state_dict(), straight.state_dict())
    assert int(records["steps"].max()) <= 200  # every finished robot's counter was reset


def test_split_false_keeps_the_static_map():
    t = trainer((), 0, split=False)
    t.run(frames=3000)
    assert t.quantizer.num_cells == 70 and int(t.trigger.loop_triggers[0]) > 0


def test_a_full_map_stops_splitting_and_learning_goes_on():
    t = trainer((), 0, max_cells=72)
    t.run(frames=4000)
    assert t.quantizer.num_cells == 72 and int(t.trigger.refused[0]) > 0
    before = t.q.table.clone()
    t.run(frames=500)
    assert not torch.equal(before, t.q.table)


def test_greedy_tests_in_the_kernel_equal_a_step_by_step_torchrl_loop():
    """The kernel's greedy tests (ties to the first action) are the TorchRL modules
    stepped one step at a time under the DETERMINISTIC exploration type."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    t = trainer()
    t.run(episodes=40)
    config = t.base_env.config
    starts = evaluation_starts(config, n=30, seed=3)
    result = evaluate(config, t.quantizer, t.q, starts, max_steps=60, ties="first")
    env = StereoNavEnv(config.replace(max_episode_steps=60), batch_size=[30], seed=0)
    rule = PaperExploration(greedy_prob=1.0, ambiguous="greedy", seed=0)
    td = env.reset(starts.clone(), set_state=True)
    steps = [-1] * 30
    taken = [[] for _ in range(30)]
    for step in range(60):
        td.set("state_index", t.quantizer.lookup(td["physical_state"]))
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rule(t.q(td))
        out = env.step(td)["next"]
        for row in range(30):
            if steps[row] < 0:
                taken[row].append(int(td["action"][row]))
                if bool(out["terminated"][row]):
                    steps[row] = step + 1
        td = out.exclude("reward", "done", "terminated", "truncated")
    assert result["steps"] == steps and any(s > 0 for s in steps)
    caught = [row for row in range(30) if steps[row] > 0]
    counts = [sum(taken[row].count(a) for row in caught) / len(caught) for a in range(5)]
    assert result["caught_actions"] == pytest.approx(counts, rel=1e-12)


def test_greedy_tests_say_how_they_failed():
    """A table that always turns left loses the target and is undone forever (a lost loop);
    one that turns towards the image centre swings across it (a turn loop)."""
    config = StereoNavConfig()
    starts = evaluation_starts(config, n=20, seed=3)
    quantizer = HybridStateQuantizer(10, 7)
    left = TabularQ(4096, 5)
    left.table.data[:, 0] = 1.0
    result = evaluate(config, quantizer, left, starts, max_steps=60)
    assert result["success_rate"] == 0 and result["caught_actions"] is None
    assert result["failures"] == {"lost_loop": 20, "turn_loop": 0, "other": 0}
    centre = TabularQ(4096, 5)
    segment = torch.arange(70) // 7  # cell ids of the 10 x 7 grid: x segment major
    centre.table.data[:70, 0] = (segment < 5).double()  # target left of centre: turn left
    centre.table.data[:70, 1] = (segment >= 5).double()
    result = evaluate(config, quantizer, centre, starts, max_steps=60)
    assert result["success_rate"] == 0 and result["failures"] == {"lost_loop": 0, "turn_loop": 20, "other": 0}
    # One step is no loop, whatever it did.
    assert evaluate(config, quantizer, left, starts, max_steps=1)["failures"] == {"lost_loop": 0, "turn_loop": 0,
                                                                                "other": 20}  # fmt: skip


def test_greedy_tests_break_ties_at_random_or_to_the_first_action():
    """ties="first": a table that has learnt nothing always takes action 0, whatever the seed,
    as a table that prefers it does; ties="random": its tests are seeded random walks. Where
    every cell has one best action the two rules agree."""
    config = StereoNavConfig()
    starts = evaluation_starts(config, n=20, seed=3)
    quantizer = HybridStateQuantizer(10, 7)
    blank, left = TabularQ(4096, 5), TabularQ(4096, 5)
    left.table.data[:, 0] = 1.0
    first = evaluate(config, quantizer, blank, starts, max_steps=60, ties="first")
    assert first == evaluate(config, quantizer, blank, starts, max_steps=60, ties="first", seed=1)
    assert first == evaluate(config, quantizer, left, starts, max_steps=60)
    assert first["failures"] == {"lost_loop": 20, "turn_loop": 0, "other": 0}
    walks = [evaluate(config, quantizer, blank, starts, max_steps=60, seed=s) for s in (0, 1)]
    assert walks[0]["steps"] != walks[1]["steps"] and walks[0]["failures"]["lost_loop"] < 20
    centre = TabularQ(4096, 5)
    centre.table.data[:70, 0] = (torch.arange(70) // 7 < 5).double()  # one best action per cell
    centre.table.data[:70, 1] = (torch.arange(70) // 7 >= 5).double()
    assert evaluate(config, quantizer, centre, starts, max_steps=60, ties="first") == evaluate(
        config, quantizer, centre, starts, max_steps=60)  # fmt: skip
    with pytest.raises(ValueError, match="ties must be one of"):
        evaluate(config, quantizer, blank, starts, ties="lowest")
    with pytest.raises(ValueError, match="greedy_prob"):
        evaluate(config, quantizer, blank, starts, ties="first", greedy_prob=0.8)


def test_bad_checkpoints_are_clear_errors(tmp_path):
    t = trainer()
    t.run(frames=100)
    good = tmp_path / "good.pt"
    save_checkpoint(t, good)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(trainer(), garbage)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(trainer(), truncated)
    with pytest.raises(ValueError, match="agent"):
        load_checkpoint(trainer(alpha=0.3), good)
    with pytest.raises(ValueError, match="agent"):
        load_checkpoint(trainer(alpha_visits=10), good)
    with pytest.raises(ValueError, match="batch_size"):
        load_checkpoint(trainer((2,)), good)
    with pytest.raises(ValueError, match="seeds"):
        load_checkpoint(trainer(seed=4), good)

    class Evil:
        def __reduce__(self):
            return (print, ("code ran",))

    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps({"format": Evil()}))
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(trainer(), evil)


def test_a_short_run_clearly_beats_the_untrained_policy():
    # lambda = 0 with the visit-count step size after 100 episodes (the paper's lambda = 0.8
    # is still behind the untrained random walk this early: the open research issue).
    t = trainer(lam=0.0, alpha_visits=10)
    starts = evaluation_starts(t.base_env.config, n=50, seed=7)
    untrained = evaluate(t.base_env.config, t.quantizer, TabularQ(4096, 5), starts)
    t.run(episodes=100)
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
    assert logged == records["steps"].double().tolist()
    assert bool((records["steps"] >= 1).all())


def test_learning_from_pixels_equals_learning_from_analytic_features():
    from torchrl_stereonav.transforms import TargetDetector

    analytic = OnlineTrainer(StereoNavEnv(batch_size=[2], seed=5))
    vision = OnlineTrainer(StereoNavEnv(batch_size=[2], seed=5, from_pixels=True),
                           observation_transform=TargetDetector())  # fmt: skip
    analytic.run(frames=400)
    vision.run(frames=400)
    same_learning(analytic, vision)
    assert analytic.quantizer.num_cells > 70 and analytic.episodes == vision.episodes
    assert isinstance(vision.env.transform, Compose) and vision.quantizer.image_width == 320


def test_run_arguments():
    t = trainer()
    with pytest.raises(ValueError, match="exactly one"):
        t.run()
    with pytest.raises(ValueError, match="exactly one"):
        t.run(episodes=1, frames=1)
    with pytest.raises(ValueError, match="int >= 0"):
        t.run(episodes=-1)
    with pytest.raises(TypeError, match="StereoNavEnv"):
        OnlineTrainer("env")
    with pytest.raises(TypeError, match="AgentConfig"):
        OnlineTrainer(StereoNavEnv(seed=0), {"n_x": 10})


# ----------------------------------------------------------------------------- presets
def test_presets_are_the_agents_base_and_options_apply_on_top():
    from torchrl_stereonav.cli import parse_config
    from torchrl_stereonav.config import BEST, BEST_STATIC, PAPER, PRESETS, ExperimentConfig

    assert PRESETS == {"paper": PAPER, "best": BEST, "best_static": BEST_STATIC} and PAPER == AgentConfig()
    # best is best_static's learner on a 10 x 6 start halved every 100 visits (docs/reproduction.md)
    assert BEST_STATIC == PAPER.replace(lost_credit="pair", alpha_visits=10, loop_window=None)
    assert BEST == BEST_STATIC.replace(n_d=6, split_visits=100, forgive_untried=True)
    assert ExperimentConfig().agent == PAPER and ExperimentConfig(preset="best").agent == BEST
    # An explicit agent wins over the preset's (the preset then only names its base).
    assert ExperimentConfig(preset="best", agent=PAPER).agent == PAPER
    with pytest.raises(ValueError, match="preset must be one of"):
        ExperimentConfig(preset="fast")
    # On the command line the agent's options change the chosen preset, including back to
    # the paper's values (None for alpha_visits).
    config = parse_config(ExperimentConfig, ["--preset", "best", "--agent.alpha_visits", "none", "--agent.lam", "0.5"])
    assert config.agent == BEST.replace(alpha_visits=None, lam=0.5) and config.preset == "best"
    assert parse_config(ExperimentConfig, ["--agent.lam", "0.5"]).agent == PAPER.replace(lam=0.5)
    with pytest.raises(SystemExit):
        parse_config(ExperimentConfig, ["--preset", "fast"])


def test_episode_records_round_trip_as_columns_and_bad_columns_are_named(tmp_path):
    t = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 2**64 - 1]))
    records = t.run(episodes=3)
    columns = records_to_tensors(records)
    assert columns["seed"].dtype == torch.uint64 and columns["return"].dtype == torch.float64
    assert set(columns) == set(RECORD_KEYS) and all(torch.equal(columns[k], records[k]) for k in RECORD_KEYS)
    path = tmp_path / "records.pt"
    torch.save(columns, path)
    again = records_from_tensors(torch.load(path, weights_only=True))
    assert same_records(again, records) and set(again["seed"].tolist()) == {0, 2**64 - 1}
    assert same_records(records_from_tensors(records_to_tensors(empty_records())), empty_records())
    assert sort_records(records)["run"].tolist() == [0, 0, 0, 1, 1, 1]  # by run, then episode
    assert sort_records(records)["episode"].tolist() == [1, 2, 3, 1, 2, 3]
    short = dict(columns, frame=columns["frame"][:-1])
    with pytest.raises(ValueError, match="records\\['frame'\\] has 5 rows"):
        records_from_tensors(short)
    with pytest.raises(ValueError, match="records\\['lost'\\] must be a 1-d torch.int64 tensor, got a torch.float32"):
        records_from_tensors(dict(columns, lost=columns["lost"].float()))
    with pytest.raises(ValueError, match="records\\['splits'\\] must be .* got None"):
        records_from_tensors({k: v for k, v in columns.items() if k != "splits"})
    with pytest.raises(ValueError, match="records must be a dict of tensors"):
        records_from_tensors([])


def test_replaying_the_tests_actions_retraces_the_tests_and_the_oracles_plans():
    from torchrl_stereonav.oracle import plan

    t = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 1]))
    t.run(episodes=30)
    config = t.base_env.config
    starts = evaluation_starts(config, 6)
    results = evaluate(config, t.quantizer, t.q, starts, max_steps=40, return_actions=True)
    for result in results:
        steps, actions = result["steps"], result["actions"]
        assert actions.shape == (6, 40)
        path = replay(config, starts, actions)
        assert torch.equal(path["pose"][:, 0], starts["start_pose"])
        for i in range(6):
            if steps[i] > 0:  # caught at its step, and the path ends there
                assert (actions[i, steps[i]:] == -1).all() and (actions[i, : steps[i]] >= 0).all()
                assert path["caught"][i].nonzero().flatten().tolist() == [int(steps[i])]
                assert torch.isnan(path["pose"][i, steps[i] + 1 :]).all()
                assert not torch.isnan(path["pose"][i, : steps[i] + 1]).any()
            else:
                assert (actions[i] >= 0).all() and not path["caught"][i].any()
    oracle = plan(config, starts["start_pose"], starts["target_position"]).steps
    best = oracle_actions(config, starts, 40)
    assert ((best >= 0).sum(-1) == oracle).all()
    retraced = replay(config, starts, best)
    assert (retraced["caught"].long().argmax(-1) == oracle).all() and not retraced["lost"].any()
    with pytest.raises(ValueError, match=r"actions must be \[S, T\] for the 6 starts, got \[5, 40\]"):
        replay(config, starts, best[:5])
    far = [i for i in range(6) if oracle[i] > 2]
    with pytest.raises(ValueError, match=re.escape(f"starts {far} have no plan of at most 2 steps")):
        oracle_actions(config, starts, 40, search=2)
    short = oracle_actions(config, starts, 3)  # the first 3 actions of each plan
    assert torch.equal(short, best[:, :3])

