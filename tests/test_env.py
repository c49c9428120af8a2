"""StereoNavEnv: specs, TorchRL integration, dynamics with values, resets, seeding, bad input."""

from __future__ import annotations

import functools
import math
import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, ParallelEnv, RewardSum, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_stereonav import StereoNavConfig, StereoNavEnv
from torchrl_stereonav.envs.stereo_nav import COLUMN_FEATURES
from torchrl_stereonav.geometry import pseudo_disparity_model


def make_env(batch_size=(), **kwargs) -> StereoNavEnv:
    """An env whose data carry the ground-truth ``pose`` (the physics tests read it)."""
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("privileged_observations", True)
    return StereoNavEnv(batch_size=batch_size, **kwargs)


def reset_at(env: StereoNavEnv, *poses) -> TensorDict:
    pose = torch.tensor(poses, dtype=torch.float64).reshape(*env.batch_size, 3)
    return env.reset(TensorDict({"start_pose": pose}, env.batch_size), set_state=True)


def act(env: StereoNavEnv, td: TensorDict, *actions) -> TensorDict:
    td["action"] = torch.tensor(actions, dtype=torch.int64).reshape(env.batch_size)
    return env.step(td)


# A start 1 m west of the target, facing it (the target is at the arena centre).
FACING = (1.0, 2.0, 0.0)


# ----------------------------------------------------------------------------- specs
@pytest.mark.parametrize("batch_size", [(), (1,), (16,)])
@pytest.mark.parametrize("from_pixels", [False, True])
def test_check_env_specs(batch_size, from_pixels):
    check_env_specs(make_env(batch_size, from_pixels=from_pixels))


def test_specs_bounds_and_dtypes():
    env = make_env((4,))
    obs = env.observation_spec
    assert obs["x_left"].dtype == torch.int64 and obs["x_left"].space.high.max() == 319
    assert obs["physical_state"].shape == (4, 2)
    assert obs["pose"].dtype == torch.float64 and obs["lost"].dtype == torch.bool
    assert env.action_spec.space.n == 5 and env.action_spec.shape == (4,)
    assert env.reward_spec.shape == (4, 1)


# ----------------------------------------------------------------------------- values
def test_observation_matches_geometry_at_a_known_pose():
    env = make_env()
    td = reset_at(env, *FACING)
    # 1 m straight ahead: edges 162.77 / 157.23 -> x_left 162, x_right 157.
    assert td["x_left"].item() == 162 and td["x_right"].item() == 157
    assert td["pseudo_disparity"].item() == 5
    assert td["physical_state"].tolist() == [162, 5]
    assert td["disparity"].item() == pytest.approx(env.rig.focal * 0.08, rel=1e-6)
    assert td["pose"].tolist() == [1.0, 2.0, 0.0]
    assert td["target_position"].tolist() == [2.0, 2.0]


def test_turning_shifts_the_image_by_f_tan_3deg():
    env = make_env()
    td = reset_at(env, *FACING)
    td = step_mdp(act(env, td, 1))  # turn right: the target moves left in the image
    edge = 160 + env.rig.focal * math.tan(math.radians(3)) * -1
    assert td["pose"][2].item() == pytest.approx(-math.radians(3))
    # Leftmost column of the left image shifts by about f tan(3 deg) = 14.5 px.
    assert 162 - td["x_left"].item() in (14, 15, 16)
    assert edge < 160


def test_forward_moves_are_6_12_24_inches():
    for action, inches in ((2, 6), (3, 12), (4, 24)):
        env = make_env()
        td = act(env, reset_at(env, 0.5, 2.0, 0.0), action)
        assert td["next", "pose"][0].item() == pytest.approx(0.5 + inches * 0.0254)
        assert td["next", "reward"].item() == 0.0


def test_catch_terminates_with_plus_1000():
    env = make_env()
    td = act(env, reset_at(env, 1.6, 2.0, 0.0), 2)  # 0.40 m -> 0.2476 m ahead
    assert td["next", "reward"].item() == 1000.0
    assert td["next", "terminated"].item() and td["next", "done"].item()
    assert not td["next", "truncated"].item() and not td["next", "lost"].item()


def test_losing_the_target_costs_1000_and_undoes_the_action():
    env = make_env()
    # Heading 24 deg left of the target bearing: the target sits near the right image border.
    start = (1.0, 2.0, math.radians(24))
    td = reset_at(env, *start)
    before = td.select("x_left", "x_right", "pseudo_disparity", "pose").clone()
    out = act(env, td, 0)  # 3 more degrees left: the target leaves the left image
    nxt = out["next"]
    assert nxt["reward"].item() == -1000.0 and nxt["lost"].item()
    assert not nxt["done"].item()
    assert nxt["pose"].tolist() == list(start)
    for key in ("x_left", "x_right", "pseudo_disparity"):
        assert nxt[key].item() == before[key].item()
    # Overshooting the target (24 in from 0.4 m) leaves it behind: lost as well.
    env = make_env()
    out = act(env, reset_at(env, 1.6, 2.0, 0.0), 4)
    assert out["next", "lost"].item() and out["next", "pose"].tolist() == [1.6, 2.0, 0.0]
    # The next step goes on from the restored pose.
    out = act(env, step_mdp(out), 2)
    assert out["next", "terminated"].item()


def test_truncation_at_the_step_cap():
    env = make_env(max_episode_steps=3)
    td = reset_at(env, *FACING)
    flags = []
    for _ in range(3):
        td = act(env, td, 0 if len(flags) % 2 == 0 else 1)
        flags.append((td["next", "truncated"].item(), td["next", "terminated"].item()))
        td = step_mdp(td)
    assert flags == [(False, False), (False, False), (True, False)]


def test_batched_rows_are_independent_robots():
    env = make_env((3,))
    td = reset_at(env, (1.6, 2.0, 0.0), (1.0, 2.0, math.radians(24)), FACING)
    out = act(env, td, 2, 0, 3)
    assert out["next", "reward"].flatten().tolist() == [1000.0, -1000.0, 0.0]
    assert out["next", "terminated"].flatten().tolist() == [True, False, False]
    assert out["next", "lost"].tolist() == [False, True, False]


def test_measured_pseudo_disparity_follows_eq4_along_rollouts():
    env = make_env((64,))
    td = env.rollout(30, break_when_any_done=False)
    nxt = td["next"]
    visible = ~nxt["terminated"].squeeze(-1)
    rel_forward = env.rig.focal * env.rig.baseline / nxt["disparity"].double()
    model = pseudo_disparity_model(env.rig, 0.06, rel_forward)
    err = (nxt["pseudo_disparity"].double() - model)[visible]
    assert float(err.abs().max()) <= 1.0 + 1e-6
    assert (nxt["pseudo_disparity"] == nxt["x_left"] - nxt["x_right"]).all()
    assert set(nxt["reward"].unique().tolist()) <= {-1000.0, 0.0, 1000.0}


def test_float_path_and_tensor_path_agree():
    """One CPU robot runs the core on floats; a batch on tensors: same trajectory."""
    generator = torch.Generator().manual_seed(3)
    actions = torch.randint(0, 5, (60,), generator=generator)
    single, batch = make_env(), make_env((3,))
    td_single = reset_at(single, 0.7, 1.1, 0.6)
    td_batch = reset_at(batch, (0.7, 1.1, 0.6), (0.7, 1.1, 0.6), (0.7, 1.1, 0.6))
    for a in actions.tolist():
        if td_single["done"].item():
            break
        td_single = act(single, td_single, a)
        td_batch = act(batch, td_batch, a, a, a)
        for key in ("x_left", "x_right", "pseudo_disparity", "lost", "reward", "done"):
            assert (td_batch["next", key] == td_single["next", key]).all(), key
        # Bit for bit: the float path takes its cosines from torch's kernel.
        assert torch.equal(td_batch["next", "pose"][1], td_single["next", "pose"])
        td_single, td_batch = step_mdp(td_single), step_mdp(td_batch)


def test_without_column_features():
    for batch in ((), (3,)):
        check_env_specs(make_env(batch, column_features=False))
        env, full = make_env(batch, column_features=False), make_env(batch)
        for _ in range(3):
            td = env.step(env.reset().set("action", torch.full(batch, 2)))
            full_td = full.step(full.reset().set("action", torch.full(batch, 2)))
            assert set(td["next"].keys()) == {"physical_state", "lost", "pose", "start_pose", "target_position",
                                              "reward", "done", "terminated", "truncated"}  # fmt: skip
            for key in td["next"].keys():
                assert torch.equal(td["next", key], full_td["next", key]), key
    assert not any(key in env.observation_spec.keys() for key in COLUMN_FEATURES)


@pytest.mark.parametrize("random_target", [False, True])
def test_partial_resets_of_a_run_equal_the_run_alone(random_target):
    """A run of a batch restarting some robots draws the same starts as the run alone."""
    seeds = [3, 4, 5]
    runs = StereoNavEnv(StereoNavConfig(random_target=random_target), batch_size=[3, 1], seed=seeds)
    alone = [StereoNavEnv(StereoNavConfig(random_target=random_target), batch_size=[1, 1], seed=[s])
             for s in seeds]  # fmt: skip
    first = runs.reset()
    for r, env in enumerate(alone):
        assert torch.equal(env.reset()["start_pose"][0], first["start_pose"][r])
    generator = torch.Generator().manual_seed(0)
    for _ in range(40):
        mask = torch.rand(3, 1, 1, generator=generator) < 0.5
        out = runs.reset(TensorDict({"_reset": mask}, [3, 1]))
        for r in mask.flatten().nonzero().flatten().tolist():
            mine = alone[r].reset()
            for key in ("start_pose", "target_position", "physical_state"):
                assert torch.equal(mine[key][0], out[key][r]), key


# ----------------------------------------------------------------------------- resets
def test_random_starts_are_valid_and_cover_the_arena():
    env = make_env((512,))
    td = env.reset()
    pose = td["pose"]
    assert (pose[:, :2] >= 0).all() and (pose[:, :2] <= 4).all()
    assert (pose[:, 2] >= -math.pi).all() and (pose[:, 2] < math.pi).all()
    # Every quadrant of the arena is used.
    quadrant = (pose[:, 0] > 2).long() * 2 + (pose[:, 1] > 2).long()
    assert torch.bincount(quadrant, minlength=4).min() > 50
    assert (td["x_left"] >= 0).all() and (td["x_right"] <= 319).all()


def test_partial_reset_leaves_other_rows_untouched():
    env = make_env((4,), max_episode_steps=5)
    td = env.reset()
    for a in (0, 1, 0):
        td = step_mdp(act(env, td, a, a, a, a))
    state_before = env.sim_state()
    before = td.exclude("action").clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    # TorchRL's contract: the caller passes the current data; rows not reset come from it.
    after = env.reset(before.clone().set("_reset", mask), set_state=False)
    raw = env.sim_state()  # and the env's own state of rows 1, 3 is untouched too
    assert all(torch.equal(raw[k][[1, 3]], state_before[k][[1, 3]]) for k in ("pose", "target", "start", "steps"))
    keys = ("x_left", "x_right", "pseudo_disparity", "disparity", "pose", "physical_state")
    for key in keys:
        assert (after[key][[1, 3]] == before[key][[1, 3]]).all(), key
    assert not (after["pose"][[0, 2]] == before["pose"][[0, 2]]).all(-1).any()
    # Step counters: rows 1 and 3 are at 3 of 5, rows 0 and 2 restarted at 0.
    for _ in range(2):
        out = act(env, after, 0, 0, 0, 0)
        after = step_mdp(out)
    assert out["next", "truncated"].flatten().tolist() == [False, True, False, True]


def test_given_start_and_target():
    env = make_env((2,))
    pose = torch.tensor([[1.0, 1.0, 0.0], [3.0, 3.0, math.pi]], dtype=torch.float64)
    target = torch.tensor([[2.0, 1.0], [2.0, 3.0]], dtype=torch.float64)
    td = env.reset(TensorDict({"start_pose": pose, "target_position": target}, [2]), set_state=True)
    assert td["physical_state"].tolist() == [[162, 5], [162, 5]]
    assert (td["target_position"] == target).all()


def test_given_start_reaches_the_env_through_transforms_and_serial_env():
    pose = torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)
    env = TransformedEnv(make_env(), StepCounter())
    td = env.reset(TensorDict({"start_pose": pose}, []), set_state=True)
    assert td["physical_state"].tolist() == [162, 5]
    serial = SerialEnv(2, functools.partial(StereoNavEnv, seed=0))
    td = serial.reset(TensorDict({"start_pose": pose.expand(2, 3).clone()}, [2]), set_state=True)
    assert td["physical_state"].tolist() == [[162, 5], [162, 5]]


def test_state_is_ignored_unless_asked_for():
    env = make_env()
    td = reset_at(env, *FACING)
    # set_state=False: a fresh random start even though the input holds a pose.
    assert env.reset(td.clone(), set_state=False)["pose"].tolist() != list(FACING)
    # Unspecified: TorchRL 0.15's rule already (0.14 would honour it with a FutureWarning).
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert env.reset(td.clone())["pose"].tolist() != list(FACING)
        through = TransformedEnv(make_env(), StepCounter())
        assert through.reset(reset_at(through, *FACING).clone())["pose"].tolist() != list(FACING)
    # Auto-resets inside rollouts never pin a robot to where its episode ended.
    env = make_env((8,), max_episode_steps=2)
    rollout = env.rollout(6, break_when_any_done=False)
    starts = rollout["pose"][:, [0, 2, 4]]
    assert not (starts[:, 1:] == starts[:, :1]).all(-1).any()


def test_random_targets_stay_clear_of_the_walls():
    env = make_env((256,), random_target=True, target_margin=0.5)
    target = env.reset()["target_position"]
    assert (target >= 0.5).all() and (target <= 3.5).all()
    assert target.std(0).min() > 0.5


# ----------------------------------------------------------------------------- seeding
@pytest.mark.parametrize("batch_size", [(), (16,)])
def test_same_seed_same_trajectories(batch_size):
    def run(seed):
        env = make_env(batch_size, seed=seed, max_episode_steps=20)
        generator = torch.Generator().manual_seed(1)

        def policy(td):
            td["action"] = torch.randint(0, 5, env.batch_size, generator=generator)
            return td

        return env.rollout(60, policy, break_when_any_done=False)

    first, second, other = run(7), run(7), run(8)
    assert (first == second).all()
    assert not (first["pose"] == other["pose"]).all()


def test_set_seed_restarts_the_start_sequence():
    env = make_env((8,))
    env.set_seed(5)
    a = env.reset()["pose"]
    env.set_seed(5)
    assert (env.reset()["pose"] == a).all()


def test_global_rng_untouched():
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    env = make_env((8,), random_target=True)
    td = env.reset()
    for _ in range(5):  # (a policy-free rollout would draw actions from the global RNG)
        td = step_mdp(act(env, td, *[2] * 8))
    env.reset(td.set("_reset", torch.ones(8, 1, dtype=torch.bool)))
    assert (torch.rand(3) == expected).all()


# ----------------------------------------------------------------------------- TorchRL
def test_serial_env():
    # Privileged: the current pose is an observation, so the workers' poses come back.
    env = SerialEnv(2, functools.partial(StereoNavEnv, seed=0, privileged_observations=True))
    td = env.rollout(10)
    assert (td["next", "pseudo_disparity"] == td["next", "x_left"] - td["next", "x_right"]).all()
    alone = StereoNavEnv(seed=0, privileged_observations=True)
    first = alone.reset()
    assert torch.equal(td["pose"][0, 0], first["pose"]) and torch.equal(td["pose"][1, 0], first["pose"])


class _Turn:
    """A deterministic policy (turn left), so that a worker's data can be replayed alone."""

    def __call__(self, td):
        return td.set("action", torch.zeros(td.batch_size, dtype=torch.int64))


@pytest.mark.parametrize("buffers", [None, False], ids=["buffered", "no-buffers"])
@pytest.mark.parametrize("kind", [SerialEnv, ParallelEnv])
def test_batched_envs_carry_the_episode_state_under_a_collector(kind, buffers):
    # Default (buffered) and unbuffered wrappers both return start_pose / target_position:
    # they are observation as well as state entries, and buffers copy observations back.
    kwargs = {} if buffers is None else {"use_buffers": buffers}
    env = kind(2, functools.partial(StereoNavEnv, batch_size=[3], max_episode_steps=3), **kwargs)
    try:
        # Seeded: TorchRL 0.14's check_env_specs on an unbuffered wrapper fails on its own when
        # its 3-step rollout ends early (a catch in step 1; 1 of 40 seeds measured).
        env.set_seed(0)
        torch.manual_seed(0)
        check_env_specs(env)
        env.set_seed(0)  # worker 0 gets seed 0, worker 1 the seed env.set_seed(0) returns
        collector = Collector(env, _Turn(), frames_per_batch=2 * 3 * 7, total_frames=2 * 3 * 7)
        (batch,) = list(collector)
        collector.shutdown()
        pose = torch.tensor([[1.0, 1.0, 0.6], [3.0, 1.0, 2.0]], dtype=torch.float64).unsqueeze(1).expand(2, 3, 3)
        td = env.reset(TensorDict({"start_pose": pose}, [2, 3]), set_state=True)  # the greedy tests' given starts
        given = env.rollout(3, auto_reset=False, tensordict=td, break_when_any_done=False)
    finally:
        if not env.is_closed:
            env.close()
    assert batch.batch_size == (2, 3, 7)
    seeds = [0, StereoNavEnv(batch_size=[3]).set_seed(0)]
    for worker, seed in enumerate(seeds):
        alone = StereoNavEnv(batch_size=[3], seed=seed, max_episode_steps=3)
        expected = alone.rollout(7, _Turn(), break_when_any_done=False)
        for key in ("start_pose", "target_position", "physical_state", ("next", "start_pose"), ("next", "reward")):
            assert torch.equal(batch[worker][key], expected[key]), (worker, key)
    assert not torch.equal(batch[0]["start_pose"], batch[1]["start_pose"])  # distinct workers
    assert (batch["start_pose"][..., :2] > 0).all() and (batch["target_position"] == 2.0).all()
    assert torch.equal(given["start_pose"], pose.unsqueeze(2).expand(2, 3, 3, 3))
    assert torch.equal(given["target_position"], torch.full((2, 3, 3, 2), 2.0, dtype=torch.float64))
    first = StereoNavEnv(batch_size=[3]).reset(TensorDict({"start_pose": pose[1]}, [3]), set_state=True)
    assert torch.equal(given[1, :, 0]["physical_state"], first["physical_state"])


def test_collector_random_policy():
    collector = Collector(make_env((4,)), None, frames_per_batch=32, total_frames=64)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].numel() == 32
    nxt = batches[1]["next"]
    assert (nxt["physical_state"][..., 1] == nxt["x_left"] - nxt["x_right"]).all()


def test_transformed_env_step_counter_and_reward_sum():
    env = TransformedEnv(make_env(), Compose(StepCounter(), RewardSum()))
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    rewards = td["next", "reward"].flatten()
    episode = td["next", "episode_reward"].flatten()
    running, expected = 0.0, []
    for r, done in zip(rewards.tolist(), td["next", "done"].flatten().tolist()):
        running += r
        expected.append(running)
        if done:
            running = 0.0
    assert episode.tolist() == expected
    assert td["next", "step_count"].flatten().tolist()[:3] == [1, 2, 3]


# ----------------------------------------------------------------------------- bad input
def test_action_dtype_shape_and_range_errors():
    env = make_env((2,))
    td = env.reset()
    with pytest.raises(TypeError, match="integer tensor"):
        td["action"] = torch.tensor([1.0, 2.0])
        env.step(td)
    with pytest.raises(TypeError, match="integer tensor"):
        td["action"] = torch.tensor([True, False])
        env.step(td)
    for bad in ([5, 0], [0, -1]):
        with pytest.raises(ValueError, match=r"action values must lie in \[0, 4\]"):
            td["action"] = torch.tensor(bad)
            env.step(td)
    with pytest.raises(ValueError, match="action must have shape"):
        env._step(TensorDict({"action": torch.tensor([0, 1, 2])}, []))
    single = make_env()
    single.reset()
    with pytest.raises(ValueError, match="action values"):
        single._step(TensorDict({"action": torch.tensor(7)}, []))


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="before reset"):
        make_env()._step(TensorDict({"action": torch.tensor(0)}, []))


@pytest.mark.parametrize(
    "overrides, error, match",
    [
        (dict(arena_size=0.0), ValueError, "arena_size"),
        (dict(target_width=-0.01), ValueError, "target_width"),
        (dict(target_width=0.08), ValueError, "must be smaller than baseline"),
        (dict(hfov_deg=180.0), ValueError, "hfov_deg"),
        (dict(hfov_deg=0.0), ValueError, "hfov_deg"),
        (dict(image_width=0), ValueError, "image_width"),
        (dict(catch_min_distance=0.3, catch_max_distance=0.2), ValueError, "catch zone"),
        (dict(max_episode_steps=0), ValueError, "max_episode_steps"),
        (dict(forward_inches=()), ValueError, "forward_inches"),
        (dict(target_position=(5.0, 1.0)), ValueError, "target_position"),
        (dict(background=0, foreground=0), ValueError, "must differ"),
        (dict(turn_deg=200.0), ValueError, "turn_deg"),
        (dict(column_features=1), ValueError, "column_features must be a bool"),
        (dict(no_such_field=1), TypeError, "unknown StereoNavConfig field"),
    ],
)
def test_impossible_configs(overrides, error, match):
    with pytest.raises(error, match=match):
        StereoNavEnv(**overrides)


def test_bad_reset_requests():
    env = make_env((2,))
    with pytest.raises(ValueError, match="wholly visible"):
        reset_at(env, FACING, (1.0, 2.0, math.pi))  # second robot faces away
    with pytest.raises(ValueError, match="outside the catch zone"):
        reset_at(env, FACING, (1.8, 2.0, 0.0))  # already in the gripper
    with pytest.raises(ValueError, match="shape"):
        env.reset(TensorDict({"start_pose": torch.zeros(2, 2, dtype=torch.float64)}, [2]), set_state=True)
    with pytest.raises(TypeError, match="floating-point"):
        env.reset(TensorDict({"start_pose": torch.zeros(2, 3, dtype=torch.int64)}, [2]), set_state=True)
    with pytest.raises(ValueError, match="batch_size"):
        StereoNavEnv(batch_size=(2, 2, 2))
    with pytest.raises(ValueError, match="one per run"):
        StereoNavEnv(batch_size=(2, 2), seed=[1, 2, 3])
    with pytest.raises(TypeError, match="StereoNavConfig"):
        StereoNavEnv(config={"arena_size": 4.0})


def test_config_replace_and_defaults_are_the_paper():
    cfg = StereoNavConfig()
    assert (cfg.arena_size, cfg.baseline, cfg.target_width, cfg.target_height) == (4.0, 0.08, 0.06, 0.15)
    assert (cfg.image_width, cfg.image_height, cfg.turn_deg) == (320, 240, 3.0)
    assert cfg.forward_inches == (6.0, 12.0, 24.0) and cfg.num_actions == 5
    assert (cfg.catch_reward, cfg.lost_reward) == (1000.0, -1000.0)
    assert cfg.catch_max_distance <= 0.35 and cfg.catch_half_width <= 0.10
    assert cfg.replace(from_pixels=True).from_pixels and not cfg.from_pixels


@pytest.mark.parametrize("random_target", [False, True])
@pytest.mark.parametrize("robots", [1, 3])
def test_run_of_a_batch_equals_the_same_seed_alone(random_target, robots):
    """Run r of an [R, B] env draws its starts from its own generator: its rows see
    exactly what a [B] env with that seed sees (resets, auto-resets, partial resets)."""
    seeds = [5, 9, 2]
    runs = StereoNavEnv(batch_size=[3, robots], seed=seeds, random_target=random_target)
    alone = [StereoNavEnv(batch_size=[robots], seed=s, random_target=random_target) for s in seeds]
    assert runs.seeds == tuple(seeds) and runs.num_runs == 3
    generator = torch.Generator().manual_seed(0)
    td = runs.reset()
    tds = [env.reset() for env in alone]
    for _ in range(120):
        action = torch.randint(0, 5, (3, robots), generator=generator)
        td.set("action", action)
        for r, env_td in enumerate(tds):
            env_td.set("action", action[r].clone())
        out, td = runs.step_and_maybe_reset(td)
        for r, env in enumerate(alone):
            env_out, tds[r] = env.step_and_maybe_reset(tds[r])
            for key in ("physical_state", "reward", "done"):
                assert torch.equal(out["next", key][r], env_out["next", key]), key
            for key in ("start_pose", "target_position"):
                assert torch.equal(td[key][r], tds[r][key]), key
            assert torch.equal(runs.pose[r], env.pose)
