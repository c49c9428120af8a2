"""Geometry: eqs. 2-8 with numbers, motion and walls (the physics kernels through their tensor adapters)."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_stereonav import geometry
from torchrl_stereonav.geometry import (
    StereoRig,
    equivalent_pseudo_disparity,
    estimate_width,
    pseudo_disparity_model,
    real_disparity,
    relative_target_position,
    step_pose,
    target_edges,
)

RIG = StereoRig()


def test_focal_from_field_of_view():
    assert RIG.focal == pytest.approx(160 / math.tan(math.radians(30)))
    assert StereoRig(hfov_deg=90.0).focal == pytest.approx(160.0)


def test_projection_is_eq8_for_each_camera():
    # Target 1 m ahead, 0.1 m to the right: u = cx + f X_cam / Z per edge.
    edges = target_edges(RIG, torch.tensor([0.1, 1.0], dtype=torch.float64), 0.06)
    f = RIG.focal
    expected = [160 + f * (0.1 + 0.04 - 0.03), 160 + f * (0.1 + 0.04 + 0.03),
                160 + f * (0.1 - 0.04 - 0.03), 160 + f * (0.1 - 0.04 + 0.03)]  # fmt: skip
    assert edges.tolist() == pytest.approx(expected, abs=1e-9)
    # Imaged width is f W / Z in both images (eq. 3, B = f).
    assert float(edges[1] - edges[0]) == pytest.approx(f * 0.06, abs=1e-9)
    assert float(edges[3] - edges[2]) == pytest.approx(f * 0.06, abs=1e-9)


@pytest.mark.parametrize("width", [0.03, 0.045, 0.06, 0.07])
def test_measured_pseudo_disparity_within_one_pixel_of_eq4(width):
    generator = torch.Generator().manual_seed(0)
    forward = 0.3 + 4.5 * torch.rand(2000, generator=generator, dtype=torch.float64)
    lateral = (torch.rand(2000, generator=generator, dtype=torch.float64) - 0.5) * 0.4 * forward
    edges = target_edges(RIG, torch.stack((lateral, forward), -1), width)
    x_left, x_right = geometry.columns(edges[:, 0], edges[:, 3], image_width=10**6)
    measured = (x_left - x_right).double()
    model = pseudo_disparity_model(RIG, width, forward)
    assert float((measured - model).abs().max()) <= 1.0
    # The bound is tight: errors of both signs occur.
    assert float((measured - model).min()) < -0.5 and float((measured - model).max()) > 0.5


def test_eq6_recovers_the_width_exactly_from_continuous_disparities():
    forward = torch.tensor([0.4, 1.0, 2.5, 4.0], dtype=torch.float64)
    for width in (0.03, 0.06, 0.12):
        d = real_disparity(RIG, forward)
        d_prime = pseudo_disparity_model(RIG, width, forward)
        assert estimate_width(RIG.baseline, d, d_prime).tolist() == pytest.approx([width] * 4)


def test_eq5_hand_computed_and_round_trip():
    # (b - W1) / (b - W2) = 0.02 / 0.05 for W1 = 6 cm, W2 = 3 cm.
    d2 = torch.tensor([5.0, 10.0, -2.0], dtype=torch.float64)
    d1 = equivalent_pseudo_disparity(d2, width=0.03, reference_width=0.06, baseline=0.08)
    assert d1.tolist() == pytest.approx([2.0, 4.0, -0.8])
    back = equivalent_pseudo_disparity(d1, width=0.06, reference_width=0.03, baseline=0.08)
    assert back.tolist() == pytest.approx(d2.tolist())
    # Physically: both objects at the same pose give equivalent continuous d'.
    for forward in (0.5, 1.7, 3.3):
        seen = torch.tensor(pseudo_disparity_model(RIG, 0.045, forward), dtype=torch.float64)
        mapped = equivalent_pseudo_disparity(seen, width=0.045, reference_width=0.06, baseline=0.08)
        assert float(mapped) == pytest.approx(pseudo_disparity_model(RIG, 0.06, forward))


def test_eq5_refuses_the_singular_width():
    with pytest.raises(ValueError, match="width must differ from the baseline"):
        equivalent_pseudo_disparity(torch.tensor([1.0]), width=0.0801, reference_width=0.06,
                                    baseline=0.08)  # fmt: skip
    with pytest.raises(ValueError, match="reference_width"):
        equivalent_pseudo_disparity(torch.tensor([1.0]), width=0.03, reference_width=0.08,
                                    baseline=0.08)  # fmt: skip


def test_relative_position_hand_computed():
    # Facing north from (2, 1): a target at (2.5, 3) is 2 m ahead and 0.5 m to the right.
    pose = torch.tensor([2.0, 1.0, math.pi / 2], dtype=torch.float64)
    rel = relative_target_position(pose, torch.tensor([2.5, 3.0], dtype=torch.float64))
    assert rel.tolist() == pytest.approx([0.5, 2.0], abs=1e-12)


def test_walls_stop_the_robot_where_it_meets_them():
    table = torch.tensor([[0.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    pose = torch.tensor(
        [[3.5, 1.0, 0.0], [3.9, 3.8, math.pi / 4], [0.2, 2.0, math.pi], [1.0, 1.0, 0.3]],
        dtype=torch.float64,
    )
    moved = step_pose(pose, torch.tensor([1, 1, 1, 1]), motion_table=table, arena_size=4.0)
    assert moved[0].tolist() == pytest.approx([4.0, 1.0, 0.0])
    # Diagonal towards the north-east corner: the east wall comes first, 0.1 / cos 45 away.
    assert moved[1].tolist() == pytest.approx([4.0, 3.9, math.pi / 4])
    assert moved[2, :2].tolist() == pytest.approx([0.0, 2.0], abs=1e-12)
    assert moved[3].tolist() == pytest.approx([1 + math.cos(0.3), 1 + math.sin(0.3), 0.3])


def test_heading_wraps_to_minus_pi_pi():
    table = torch.tensor([[0.05, 0.0]], dtype=torch.float64)
    pose = torch.tensor([[1.0, 1.0, math.pi - 0.01]], dtype=torch.float64)
    x, y, heading = step_pose(pose, torch.tensor([0]), motion_table=table, arena_size=4.0)[0].tolist()
    assert heading == pytest.approx(-math.pi + 0.04)
    assert (x, y) == (1.0, 1.0)


def test_heading_exactly_zero_is_safe_for_the_wall_test():
    # sin is computed as cos(h - pi/2), never exactly 0, so no 0/0 in the wall distance.
    table = torch.tensor([[0.0, 0.5]], dtype=torch.float64)
    pose = torch.tensor([[3.0, 3.0, 0.0], [3.0, 3.0, math.pi / 2]], dtype=torch.float64)
    moved = step_pose(pose, torch.tensor([0, 0]), motion_table=table, arena_size=4.0)
    assert moved[0].tolist() == pytest.approx([3.5, 3.0, 0.0])
    assert moved[1].tolist() == pytest.approx([3.0, 3.5, math.pi / 2])
    assert bool(torch.isfinite(moved).all())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(baseline=0.0), "baseline"),
        (dict(image_width=0), "image_width"),
        (dict(image_height=240.0), "image_height"),
        (dict(hfov_deg=0.0), "hfov_deg"),
        (dict(hfov_deg=180.0), "hfov_deg"),
        (dict(camera_height=-0.1), "camera_height"),
    ],
)
def test_rig_rejects_impossible_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StereoRig(**kwargs)
