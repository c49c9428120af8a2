"""The oracle: hand-made cases, brute-force optimality, executability, solvable starts."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_stereonav import StereoNavConfig, StereoNavEnv
from torchrl_stereonav.oracle import OraclePolicy, plan

CFG = StereoNavConfig()


@pytest.mark.parametrize(
    "pose, steps, first",
    [
        ((1.6, 2.0, 0.0), 1, 2),  # 0.40 m ahead: 6 in lands 0.25 m ahead, in the zone
        ((1.0, 2.0, 0.0), 2, 2),  # 1 m: 24 + 6 in (either order; smallest first action 2)
        ((1.55, 2.0, 0.0), 1, 2),
        ((0.6, 2.0, 0.0), 2, 4),  # 1.4 m: only 24 + 24 in (ends 0.18 m ahead) does it in two
    ],
)
def test_hand_made_cases(pose, steps, first):
    result = plan(CFG, torch.tensor(pose, dtype=torch.float64))
    assert result.steps.tolist() == [steps]
    assert result.first_action.tolist() == [first]


def test_a_start_needing_turns_first():
    # 12 degrees off the bearing at 0.40 m: the zone's 5 cm half width needs turning first.
    pose = torch.tensor([1.6, 2.0, math.radians(12)], dtype=torch.float64)
    result = plan(CFG, pose)
    # Turning right (action 1) brings the target towards the axis.
    assert result.first_action.tolist() == [1]
    assert result.steps.item() >= 2


def replay(starts: torch.Tensor, sequences: list[tuple[int, ...]]) -> torch.Tensor:
    """Whether each action sequence, from its start, catches the target at any step."""
    n = len(sequences)
    env = StereoNavEnv(batch_size=[n], seed=0)
    td = env.reset(TensorDict({"start_pose": starts.expand(n, 3).clone()}, [n]), set_state=True)
    caught = torch.zeros(n, dtype=torch.bool)
    for step in range(len(sequences[0])):
        td["action"] = torch.tensor([seq[step] for seq in sequences])
        out = env.step(td)
        caught |= out["next", "terminated"].squeeze(-1)
        td = out["next"].exclude("reward", "done", "terminated", "truncated")
    return caught


def test_brute_force_no_shorter_plan_exists():
    env = StereoNavEnv(batch_size=[400], seed=11)
    starts = env.reset()["start_pose"]
    result = plan(CFG, starts)
    checked = 0
    for steps in (2, 3, 4):
        picks = (result.steps == steps).nonzero().flatten()[:3]
        for i in picks.tolist():
            shorter = list(itertools.product(range(5), repeat=steps - 1))
            assert not replay(starts[i], shorter).any(), (starts[i], steps)
            checked += 1
    assert checked >= 6


def test_following_the_oracle_catches_in_exactly_its_step_count():
    env = StereoNavEnv(batch_size=[16], seed=4, privileged_observations=True)
    td = env.reset()
    expected = plan(CFG, td["start_pose"], td["target_position"]).steps
    policy = OraclePolicy(env.config)
    rollout = env.rollout(40, policy, tensordict=td, auto_reset=False, break_when_all_done=True,
                          break_when_any_done=False)  # fmt: skip
    terminated = rollout["next", "terminated"].squeeze(-1)
    first_catch = terminated.long().argmax(dim=1) + 1
    assert terminated.any(dim=1).all()
    assert (first_catch == expected).all()
    # Shortest plans never waste a step losing the target.
    for row in range(16):
        assert not rollout["next", "lost"][row, : first_catch[row]].any()


def test_random_starts_are_all_solvable():
    env = StereoNavEnv(batch_size=[120], seed=2)
    td = env.reset()
    result = plan(CFG, td["start_pose"], td["target_position"])
    assert (result.steps >= 1).all()
    # Random targets too.
    env = StereoNavEnv(batch_size=[40], seed=3, random_target=True)
    td = env.reset()
    assert (plan(env.config, td["start_pose"], td["target_position"]).steps >= 1).all()


def test_max_steps_cutoff_and_bad_arguments():
    far = torch.tensor([0.05, 0.05, math.atan2(1.95, 1.95)], dtype=torch.float64)
    assert plan(CFG, far, max_steps=2).steps.tolist() == [-1]
    assert plan(CFG, far).steps.item() > 2
    with pytest.raises(ValueError, match="max_steps"):
        plan(CFG, far, max_steps=-1)
    with pytest.raises(ValueError, match="pose"):
        plan(CFG, torch.zeros(4, 2))


def test_plans_are_memoized_by_task_depth_and_starts_and_handed_out_as_copies(monkeypatch):
    import torchrl_stereonav.oracle as oracle

    searches = []
    real = oracle._search
    monkeypatch.setattr(oracle, "_search", lambda *a, **k: searches.append(1) or real(*a, **k))
    monkeypatch.setattr(oracle, "_CACHE", type(oracle._CACHE)())
    far = torch.tensor([[1.0, 2.0, 0.0], [0.6, 2.0, 0.0]], dtype=torch.float64)
    first = plan(CFG, far)
    first.steps.fill_(99)  # a caller's copy: the memo keeps the searched plan
    again = plan(CFG, far)
    assert again.steps.tolist() == [2, 2] and again.first_action.tolist() == [2, 4] and len(searches) == 1
    assert plan(CFG, far, max_steps=1).steps.tolist() == [-1, -1]  # another depth: searched
    nearer = far.clone()
    nearer[1, 0] = 1.0
    assert plan(CFG, nearer).steps.tolist() == [2, 2] and plan(CFG.replace(turn_deg=6.0), far) is not None
    assert len(searches) == 4  # new starts and a new task are searched too
    monkeypatch.setattr(oracle, "_CACHE_SIZE", 2)
    for k in range(3):
        plan(CFG, far[:1] + k * 0.01)
    assert len(oracle._CACHE) == 2


def test_a_search_over_its_memory_budget_is_split_and_a_single_start_over_it_reports_minus_one(monkeypatch):
    import torchrl_stereonav.oracle as oracle
    from torchrl_stereonav.training import evaluate, evaluation_starts
    from torchrl_stereonav.training import OnlineTrainer

    config = StereoNavConfig()
    starts = evaluation_starts(config, 100, 2024)  # one start's layers peak at 141k rows, all 100 at 425k
    whole = plan(config, starts["start_pose"], starts["target_position"])
    monkeypatch.setattr(oracle, "_CACHE", type(oracle._CACHE)())
    monkeypatch.setattr(oracle, "_MAX_LAYER_ROWS", 150_000)  # each start alone fits, 100 together do not
    searches, original = [], oracle._search
    monkeypatch.setattr(oracle, "_search", lambda *a, **k: searches.append(a[1].shape[0]) or original(*a, **k))
    split = plan(config, starts["start_pose"], starts["target_position"])
    assert searches[0] == 100 and len(searches) > 1
    assert torch.equal(split.steps, whole.steps) and torch.equal(split.first_action, whole.first_action)
    monkeypatch.setattr(oracle, "_MAX_LAYER_ROWS", 50)  # no start's search fits past a few layers
    oracle._CACHE.clear()
    cut = plan(config, starts["start_pose"], starts["target_position"])
    assert ((cut.steps == whole.steps) | (cut.steps == -1)).all() and (cut.steps == -1).any()
    # The tests' oracle figures are over the planned starts alone, and say how many were not.
    trainer = OnlineTrainer(StereoNavEnv(seed=0))
    trainer.run(episodes=5)
    test = evaluate(config, trainer.quantizer, trainer.q, starts, oracle_steps=cut.steps)
    planned = cut.steps >= 0
    assert test["oracle_unplanned"] == int((~planned).sum())
    assert test["oracle_mean_steps"] == pytest.approx(float(cut.steps[planned].double().mean()))
    counted = torch.tensor([s if s >= 0 else config.max_episode_steps for s in test["steps"]]).double()
    assert test["steps_ratio_to_oracle"] == pytest.approx(float(counted[planned].mean()) / test["oracle_mean_steps"])
    nothing = evaluate(config, trainer.quantizer, trainer.q, starts, oracle_steps=torch.full((100,), -1))
    assert nothing["oracle_mean_steps"] is None and nothing["steps_ratio_to_oracle"] is None and nothing["spl"] is None
