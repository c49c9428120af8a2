"""Bad env inputs end in a clear error (naming what is wrong), never a hang or a silent result."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import StepCounter, TransformedEnv

from torchrl_stereonav import StereoNavConfig, StereoNavEnv
from benchmarks import bad_inputs
from torchrl_stereonav.oracle import plan


@pytest.mark.parametrize(
    "overrides, names",
    [
        ({"arena_size": math.inf}, ["arena_size", "finite"]),
        ({"baseline": math.nan}, ["baseline"]),
        ({"catch_reward": math.inf}, ["catch_reward", "finite"]),
        ({"lost_reward": -math.inf}, ["lost_reward", "finite"]),
        ({"catch_reward": 1e308}, ["catch_reward", "1e+30"]),
        ({"lost_reward": -1e308}, ["lost_reward", "1e+30"]),
        ({"target_width": 0.08}, ["target_width", "baseline"]),
        ({"target_width": 5.0}, ["target_width", "baseline"]),
        ({"hfov_deg": 179.9}, ["hfov_deg", "1 px"]),
        ({"image_width": 1}, ["image_width", "1 px"]),
        ({"target_width": 0.0795}, ["target_width", "1 px"]),
        ({"forward_inches": (6.0, math.inf)}, ["forward_inches"]),
        ({"forward_inches": "abc"}, ["forward_inches"]),
        ({"target_position": (2.0, math.nan)}, ["target_position"]),
    ],
)
def test_config_refuses_values_that_break_the_task(overrides, names):
    with pytest.raises(ValueError) as error:
        StereoNavConfig(**overrides)
    for name in names:
        assert name in str(error.value)


@pytest.mark.parametrize("batch_size", [(), (8,)])
@pytest.mark.parametrize(
    "overrides, names",
    [
        ({"hfov_deg": 0.5}, ["hfov_deg", "target_width", "never wholly inside"]),
        ({"catch_max_distance": 5.0, "catch_half_width": 5.0}, ["catch_max_distance", "catch zone"]),
        ({"arena_size": 0.05, "target_position": (0.02, 0.02), "target_margin": 0.0}, ["arena_size"]),
    ],
)
def test_a_config_without_valid_starts_is_refused_at_construction(batch_size, overrides, names):
    with pytest.raises(ValueError, match="no valid start pose") as error:
        StereoNavEnv(batch_size=batch_size, seed=0, **overrides)
    for name in names:
        assert name in str(error.value)


def test_a_config_whose_starts_are_rare_is_refused_before_a_reset_can_fail_mid_training():
    # Found by the property tests: about 1 candidate in 10^4 valid, so the first resets may
    # succeed and a later one fail after 16,384 candidates; the construction-time probe of
    # 64 starts refuses it at once, naming the fields.
    rare = {"arena_size": 1.0, "target_width": 0.04, "image_width": 40, "image_height": 6, "hfov_deg": 10.0,
            "random_target": True, "target_margin": 0.125, "target_position": (0.5, 0.5)}  # fmt: skip
    with pytest.raises(ValueError, match=r"no valid start pose.*hfov_deg \(10.0\).*arena_size \(1.0\)"):
        StereoNavEnv(batch_size=[2], seed=0, **rare)
    StereoNavEnv(batch_size=[2], seed=0, **{**rare, "hfov_deg": 60.0}).reset()  # common starts pass


def test_wide_lenses_and_small_targets_stay_allowed():
    # The 1-px rule only refuses degenerate rigs: 120 degrees and a 3-cm target are fine.
    for overrides in ({"hfov_deg": 120.0}, {"target_width": 0.03}, {"image_width": 40}):
        env = StereoNavEnv(batch_size=[4], seed=0, **overrides)
        assert plan(env.config, *[t for t in (env.reset()["start_pose"], env.target_position)]).steps.min() > 0


def test_given_target_outside_the_arena_or_nan_is_named():
    env = StereoNavEnv(batch_size=[2], seed=0)
    pose = torch.tensor([[1.0, 2.0, 0.0]] * 2, dtype=torch.float64)
    for bad in (torch.tensor([[2.0, 2.0], [4.5, 2.0]]), torch.tensor([[2.0, 2.0], [math.nan, 2.0]])):
        with pytest.raises(ValueError, match=r"'target_position' must lie inside the arena.*rows: \[1\]"):
            env.reset(TensorDict({"start_pose": pose, "target_position": bad.double()}, [2]), set_state=True)
    with pytest.raises(ValueError, match=r"'start_pose' must be finite.*rows: \[0\]"):
        bad_pose = pose.clone()
        bad_pose[0, 2] = math.nan
        env.reset(TensorDict({"start_pose": bad_pose}, [2]), set_state=True)


@pytest.mark.parametrize("batch_size", [(4,), (2, 2)])
def test_reset_mask_alone_keeps_the_other_rows(batch_size):
    env = StereoNavEnv(batch_size=batch_size, seed=0)
    before = env.reset()
    mask = torch.tensor([True, False, True, False]).reshape(*batch_size, 1)
    after = env.reset(TensorDict({"_reset": mask}, batch_size))
    keep = ~mask.squeeze(-1)
    for key in ("start_pose", "target_position", "physical_state", "x_left", "pseudo_disparity"):
        assert torch.equal(after[key][keep], before[key][keep]), key
    assert not (after["start_pose"][~keep] == before["start_pose"][~keep]).all(-1).any()
    assert torch.equal(after["start_pose"], env.pose)  # no step since: the start is the pose


@pytest.mark.parametrize("transformed", [False, True])
def test_classic_reset_after_a_catch_draws_fresh_starts(transformed):
    # The scenario is the bad-input probe's idiom (benchmarks/bad_inputs.py), here also
    # through a TransformedEnv: a catch, then a reset of the done row from step_mdp's output.
    assert bad_inputs.reset_after_catch(transformed)


def test_unusable_devices_are_named():
    with pytest.raises(ValueError, match="device 'no_such_device'"):
        StereoNavEnv(device="no_such_device")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device .*cuda.* is not usable"):
            StereoNavEnv(device="cuda")
    env = StereoNavEnv(batch_size=[2], seed=0)
    assert env.to("cpu") is env
    assert TransformedEnv(env, StepCounter()).to("cpu").base_env is env
    with pytest.raises(ValueError, match="cannot move from cpu to 'meta'"):
        env.to("meta")


@pytest.mark.parametrize("seed", [1.5, True, -1, 2**64, "3", [0, 2**70]])
def test_bad_seeds_are_refused(seed):
    with pytest.raises(ValueError, match="seed must be"):
        StereoNavEnv(batch_size=[2, 1], seed=seed)


def test_largest_seeds_work():
    env = StereoNavEnv(batch_size=[2, 1], seed=[2**64 - 1, 0])
    assert env.seeds == (2**64 - 1, 0)
    assert env.reset()["start_pose"].shape == (2, 1, 3)


# ----------------------------------------------------------------------------- configs
from torchrl_stereonav.config import AgentConfig, EvalConfig, ExperimentConfig  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer  # noqa: E402


@pytest.mark.parametrize(
    "make, names",
    [
        (lambda: AgentConfig(split="no"), ["split", "bool"]),
        (lambda: AgentConfig(alpha=True), ["alpha"]),
        (lambda: AgentConfig(gamma=True), ["gamma"]),
        (lambda: AgentConfig(lam=math.nan), ["lam"]),
        (lambda: AgentConfig(greedy_prob=1.5), ["greedy_prob"]),
        (lambda: AgentConfig(n_x=2.0), ["n_x"]),
        (lambda: AgentConfig(max_cells=10), ["max_cells", "70"]),
        (lambda: EvalConfig(seed=2**70), ["seed", "2**64"]),
        (lambda: EvalConfig(starts=0), ["starts"]),
        (lambda: ExperimentConfig(seeds=(1.5,)), ["seeds"]),
        (lambda: ExperimentConfig(seeds=(2**70,)), ["seeds", "2**64"]),
        (lambda: ExperimentConfig(seeds=5), ["seeds"]),
        (lambda: ExperimentConfig(seeds=(0, 0)), ["seeds", "repeat"]),
        (lambda: ExperimentConfig(env={"n_x": 10}), ["env", "StereoNavConfig"]),
        (lambda: ExperimentConfig(agent=AgentConfig(n_x=400)), ["n_x", "320"]),
        (lambda: ExperimentConfig(agent=AgentConfig(n_d=40)), ["n_d=40"]),
        (lambda: OnlineTrainer("env"), ["env", "StereoNavEnv"]),
        (lambda: OnlineTrainer(StereoNavEnv(), {"n_x": 10}), ["agent", "AgentConfig"]),
    ],
)
def test_configs_and_constructors_name_what_is_wrong(make, names):
    with pytest.raises((ValueError, TypeError)) as error:
        make()
    for name in names:
        assert name in str(error.value), str(error.value)


def test_one_run_of_one_robot_has_the_run_dimension():
    # batch [1, 1] (one seed of a recipe, and what its per-seed checkpoints load into) takes
    # the one-robot float path: its outputs keep both batch dimensions.
    from torchrl.envs.utils import check_env_specs

    check_env_specs(StereoNavEnv(batch_size=[1, 1], seed=[3]))
    alone = StereoNavEnv(seed=3).reset()
    td = StereoNavEnv(batch_size=[1, 1], seed=[3]).reset()
    assert td["physical_state"].shape == (1, 1, 2) and td["start_pose"].shape == (1, 1, 3)
    assert torch.equal(td["start_pose"][0, 0], alone["start_pose"]) and torch.equal(td["physical_state"][0, 0], alone["physical_state"])
    batch = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[5, 3]))
    batch.run(episodes=3)
    single = OnlineTrainer(StereoNavEnv(batch_size=[1, 1], seed=[3]))
    single.load_state_dict(batch.run_state_dict(1))
    batch.run(episodes=2)
    single.run(episodes=2)
    assert torch.equal(single.q.values[0], batch.q.values[1])
    assert torch.equal(single.quantizer.map.table[0], batch.quantizer.map.table[1])


def test_the_oracle_refuses_unsolvable_targets_and_plans_in_large_arenas():
    config = StereoNavConfig()
    start = torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)
    for target in ([4.5, 2.0], [math.nan, 2.0]):  # before: a 40-s search that could only fail
        with pytest.raises(ValueError, match="target_position must lie inside the arena"):
            plan(config, start, torch.tensor(target, dtype=torch.float64))
    with pytest.raises(ValueError, match="pose must lie inside the arena"):
        plan(config, torch.tensor([5.0, 2.0, 0.0], dtype=torch.float64))
    # A 10-m arena: the merge keys are sized to it (they covered 8 m before).
    big = StereoNavConfig(arena_size=10.0, target_position=(9.0, 9.0))
    assert plan(big, torch.tensor([8.0, 9.0, 0.0], dtype=torch.float64)).steps.tolist() == [2]
    with pytest.raises(ValueError, match="too deep"):
        plan(config, start, max_steps=10**6)
