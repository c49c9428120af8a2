"""TargetDetector (the vision path) and WidthEquivalence (eqs. 5-6)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.transforms import HybridStateQuantizer, TargetDetector, WidthEquivalence


# ----------------------------------------------------------------------------- detector
def test_detector_equals_the_analytic_columns_on_clean_renders():
    data = StereoNavEnv(batch_size=[24], seed=5, from_pixels=True).rollout(
        10, break_when_any_done=False
    )
    nxt = data["next"]
    visible = ~nxt["terminated"].squeeze(-1)
    measured = TargetDetector()(nxt.clone())
    for key in ("x_left", "x_right", "pseudo_disparity", "physical_state"):
        assert torch.equal(measured[key][visible], nxt[key][visible]), key
    assert measured["target_found"].all()


def test_not_found_and_light_targets():
    blank = torch.full((2, 240, 320, 3), 200, dtype=torch.uint8)
    x_left, x_right, found = TargetDetector().measure(blank, blank)
    assert x_left.tolist() == [-1, -1] and x_right.tolist() == [-1, -1] and not found.any()
    env = StereoNavEnv(seed=0, from_pixels=True, background=0, foreground=255)
    td = env.reset()
    x_left, x_right, found = TargetDetector(threshold=128, dark_target=False).measure(
        td["pixels_left"], td["pixels_right"]
    )
    assert (int(x_left), int(x_right), bool(found)) == (int(td["x_left"]), int(td["x_right"]), True)


def test_pipeline_from_pixels_gives_the_same_states_as_analytic_features():
    def run(transforms):
        env = TransformedEnv(StereoNavEnv(batch_size=[4], seed=9, from_pixels=True), transforms)
        check_env_specs(env)
        env.set_seed(9)
        td = env.reset()
        generator = torch.Generator().manual_seed(0)
        indices = [td["state_index"].clone()]
        for _ in range(15):
            td["action"] = torch.randint(0, 5, (4,), generator=generator)
            td = step_mdp(env.step(td))
            indices.append(td["state_index"].clone())
        return torch.stack(indices)

    analytic = run(HybridStateQuantizer())
    vision = run(Compose(TargetDetector(), HybridStateQuantizer()))
    assert torch.equal(analytic, vision)


def test_detector_bad_input():
    with pytest.raises(ValueError, match="threshold"):
        TargetDetector(threshold=300)
    with pytest.raises(TypeError, match="uint8"):
        TargetDetector().measure(torch.zeros(240, 320, 3), torch.zeros(240, 320, 3))


# ----------------------------------------------------------------------------- width
def at_pose(width: float, pose) -> TensorDict:
    env = StereoNavEnv(batch_size=[len(pose)], target_width=width)
    return env.reset(TensorDict({"start_pose": torch.tensor(pose, dtype=torch.float64)}, [len(pose)]),
                     set_state=True)  # fmt: skip


POSES = [(1.5, 2.0, 0.0), (1.0, 1.8, 0.1), (0.3, 2.2, -0.05), (1.7, 2.05, 0.1), (2.0, 0.8, 1.5)]


def test_given_width_maps_to_the_reference_within_quantisation():
    narrow, reference = at_pose(0.03, POSES), at_pose(0.06, POSES)
    mapped = WidthEquivalence(0.06, width=0.03)(narrow.clone())
    # Hand-computed factor (b - W1) / (b - W2) = 0.02 / 0.05.
    expected = torch.round(0.4 * narrow["pseudo_disparity"].double()).long()
    assert torch.equal(mapped["pseudo_disparity"], expected)
    assert torch.equal(mapped["physical_state"][:, 0], narrow["x_left"])
    # Against the 6-cm target at the same poses: both measurements are within 1 px of eq. 4.
    assert (mapped["pseudo_disparity"] - reference["pseudo_disparity"]).abs().max() <= 1
    # A wider target (7 cm > the mapped-to 6 cm) works the same way, factor 0.02 / 0.01.
    wide = at_pose(0.07, POSES)
    mapped = WidthEquivalence(0.06, width=0.07)(wide.clone())
    assert (mapped["pseudo_disparity"] - reference["pseudo_disparity"]).abs().max() <= 2


def test_shift_x_left_maps_a_centred_target_to_the_reference_within_quantisation():
    """With shift_x_left the equivalent x_left is x2 + (W2 - W1) d'2 / (2 (b - W2)): for 3 cm
    seen and 6 cm learnt that is x2 - 0.3 d'2 (hand-computed: 0.015 / 0.05), and both the
    mapped x_left and d' then agree with what the 6-cm target shows from the same poses
    (within rounding of the two one-pixel measurements), where the paper's x_left is off by
    0.3 d'."""
    narrow, reference = at_pose(0.03, POSES), at_pose(0.06, POSES)
    mapped = WidthEquivalence(0.06, width=0.03, shift_x_left=True, image_width=320)(narrow.clone())
    expected_x = torch.round(narrow["x_left"].double() - 0.3 * narrow["pseudo_disparity"].double()).long()
    assert torch.equal(mapped["x_left"], expected_x) and torch.equal(mapped["physical_state"][:, 0], expected_x)
    assert torch.equal(mapped["pseudo_disparity"], torch.round(0.4 * narrow["pseudo_disparity"].double()).long())
    assert (mapped["x_left"] - reference["x_left"]).abs().max() <= 1
    paper = WidthEquivalence(0.06, width=0.03)(narrow.clone())
    assert (paper["x_left"] - reference["x_left"]).abs().max() >= 3  # the paper's x_left: the narrow edge
    wide = at_pose(0.07, POSES)  # wider than the reference: the edge moves right, + 0.005 / 0.01 d'
    mapped = WidthEquivalence(0.06, width=0.07, shift_x_left=True, image_width=320)(wide.clone())
    assert torch.equal(mapped["x_left"], torch.round(wide["x_left"].double() + 0.5 * wide["pseudo_disparity"]).long())
    assert (mapped["x_left"] - reference["x_left"]).abs().max() <= 2
    # In an env the image width comes from the x_left spec; a shift off the image keeps its edge column.
    env = TransformedEnv(StereoNavEnv(target_width=0.07), WidthEquivalence(0.06, width=0.07, shift_x_left=True))
    check_env_specs(env)  # the shifted x_left keeps the env's x_left spec
    edge = env.reset(TensorDict({"start_pose": torch.tensor([1.5, 2.0, -0.2], dtype=torch.float64)}, []),
                     set_state=True)  # fmt: skip
    raw = StereoNavEnv(target_width=0.07).reset(TensorDict({"start_pose": torch.tensor([1.5, 2.0, -0.2],
                                                 dtype=torch.float64)}, []), set_state=True)  # fmt: skip
    assert int(edge["x_left"]) == min(319, round(int(raw["x_left"]) + 0.5 * int(raw["pseudo_disparity"])))
    with pytest.raises(ValueError, match="needs image_width"):
        WidthEquivalence(0.06, width=0.03, shift_x_left=True)(narrow.clone())
    with pytest.raises(ValueError, match="image_width must be an int"):
        WidthEquivalence(0.06, width=0.03, shift_x_left=True, image_width=0)
    with pytest.raises(TypeError, match="shift_x_left must be a bool"):
        WidthEquivalence(0.06, width=0.03, shift_x_left="yes")


def test_round_trip_between_widths():
    d = torch.arange(0, 60)
    td = TensorDict({"pseudo_disparity": d, "x_left": torch.zeros_like(d)}, [60])
    there = WidthEquivalence(0.03, width=0.06)(td.clone())  # 6 cm seen, 3 cm reference: x 2.5
    back = WidthEquivalence(0.06, width=0.03)(there.clone())
    assert torch.equal(there["pseudo_disparity"][:5], torch.round(2.5 * d[:5].double()).long())
    assert (back["pseudo_disparity"] - d).abs().max() <= 1


def test_online_width_estimate_converges():
    env = TransformedEnv(StereoNavEnv(batch_size=[8], seed=3, target_width=0.03), WidthEquivalence(0.06))
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)
    estimate = td["next", "width_estimate"][:, -1]
    assert (estimate - 0.03).abs().max() < 0.006
    # The first estimate of an episode is eq. 6 on its first observation alone
    # (x_left and x_right are untouched by the transform, so the raw d' is their difference).
    d = td["disparity"][:, 0].double()
    raw = (td["x_left"][:, 0] - td["x_right"][:, 0]).double()
    torch.testing.assert_close(td["width_estimate"][:, 0].double(), 0.08 * (d - raw) / d,
                               rtol=1e-6, atol=1e-7)  # fmt: skip


def test_singular_widths_are_refused():
    with pytest.raises(ValueError, match="width must be > 0 and differ from the baseline"):
        WidthEquivalence(0.06, width=0.0805)
    with pytest.raises(ValueError, match="reference_width"):
        WidthEquivalence(0.08, width=0.03)


def test_online_estimates_at_or_past_the_baseline_are_the_nearest_admitted_width_and_counted():
    # d' = 0 at d = 10 px means W = b; d' = -1 means W past b; d' = 2 at d = 16 px is 7 cm.
    td = TensorDict({"pseudo_disparity": torch.tensor([0, -1, 2]), "x_left": torch.tensor([5, 5, 5]),
                     "disparity": torch.tensor([10.0, 10.0, 16.0])}, [3])  # fmt: skip
    eq = WidthEquivalence(0.06)
    out = eq(td.clone())
    torch.testing.assert_close(out["width_estimate"], torch.tensor([0.079, 0.079, 0.07]))
    assert out["width_clipped"].tolist() == [True, True, False]
    # eq. 5 at the nearest admitted width: d'_1 = (b - W1) d'_2 / min_gap; 0.02 * 2 / 0.01 = 4
    assert out["pseudo_disparity"].tolist() == [0, -20, 4]
    assert (eq.clipped_steps, eq.estimated_steps) == (2, 3)


def test_width_equivalence_needs_the_column_features():
    env = TransformedEnv(StereoNavEnv(column_features=False), WidthEquivalence(0.06, width=0.03))
    with pytest.raises(KeyError, match="column_features=True"):
        env.observation_spec


def test_estimate_restarts_only_for_reset_rows():
    eq = WidthEquivalence(0.06)
    env = TransformedEnv(StereoNavEnv(batch_size=[2], seed=0, target_width=0.03), eq)
    td = env.reset()
    for _ in range(3):
        td["action"] = torch.tensor([0, 1])
        td = step_mdp(env.step(td))
    sums = eq._sums[1].clone()
    out = env.reset(td.set("_reset", torch.tensor([[True], [False]])), set_state=False)
    assert eq._sums[1][1] == sums[1]  # robot 1 keeps its four observations
    # robot 0 restarted: its sum holds only the new start's disparity
    assert float(eq._sums[1][0]) == pytest.approx(float(out["disparity"][0]))


# ----------------------------------------------------------------------------- downsampling
def test_downsample_image_block_means_and_specs():
    from torchrl.envs import CatTensors, GrayScale, ToTensorImage

    from torchrl_stereonav.transforms import DownsampleImage

    keys = ["pixels_left", "pixels_right"]
    env = TransformedEnv(
        StereoNavEnv(batch_size=[2], seed=0, from_pixels=True),
        Compose(ToTensorImage(in_keys=keys), GrayScale(in_keys=keys), DownsampleImage(4, in_keys=keys),
                CatTensors(in_keys=keys, out_key="pixels", dim=-3)),  # fmt: skip
    )
    check_env_specs(env)
    td = env.reset()
    assert td["pixels"].shape == (2, 2, 60, 80)
    raw = env.base_env.reset(td.select("start_pose").clone(), set_state=True)
    grey = raw["pixels_left"][0, ..., 0].double() / 255  # the renders are grey: R = G = B
    block = grey.reshape(60, 4, 80, 4).mean(dim=(1, 3))
    torch.testing.assert_close(td["pixels"][0, 0].double(), block, atol=1e-3, rtol=0)
    with pytest.raises(ValueError, match="multiple of factor"):
        DownsampleImage(7, in_keys=["a"])(TensorDict({"a": torch.zeros(1, 10, 10)}, []))
    with pytest.raises(TypeError, match="float images"):
        DownsampleImage(2, in_keys=["a"])(TensorDict({"a": torch.zeros(1, 4, 4, dtype=torch.uint8)}, []))
