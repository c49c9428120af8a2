"""Rendered stereo images agree exactly with the analytic columns."""

from __future__ import annotations

import pytest
import torch

from torchrl_stereonav import StereoNavEnv


def target_columns(image: torch.Tensor, foreground: int) -> tuple[torch.Tensor, torch.Tensor]:
    """First and last column holding a target pixel, per image of ``[B, H, W, 3]``."""
    hit = (image[..., 0] == foreground).any(dim=-2)  # [B, W]
    columns = torch.arange(image.shape[-2])
    first = torch.where(hit, columns, image.shape[-2]).amin(-1)
    last = torch.where(hit, columns, -1).amax(-1)
    return first, last


def test_pixels_agree_exactly_with_x_left_and_x_right():
    env = StereoNavEnv(batch_size=[32], seed=0, from_pixels=True)
    td = env.rollout(8, break_when_any_done=False)
    nxt = td["next"]
    visible = ~nxt["terminated"].squeeze(-1)
    left = nxt["pixels_left"][visible]
    right = nxt["pixels_right"][visible]
    first_left, _ = target_columns(left, 0)
    _, last_right = target_columns(right, 0)
    assert (first_left == nxt["x_left"][visible]).all()
    assert (last_right == nxt["x_right"][visible]).all()
    assert visible.sum() > 200


def test_images_are_two_grey_levels_and_the_right_image_is_shifted_left():
    env = StereoNavEnv(seed=1, from_pixels=True, background=230, foreground=10)
    td = env.reset()
    left, right = td["pixels_left"], td["pixels_right"]
    assert left.shape == (240, 320, 3) and left.dtype == torch.uint8
    assert set(left.unique().tolist()) == {10, 230} and set(right.unique().tolist()) == {10, 230}
    assert (left[..., 0] == left[..., 2]).all()
    first_left, last_left = target_columns(left.unsqueeze(0), 10)
    first_right, last_right = target_columns(right.unsqueeze(0), 10)
    # The right camera sees the target further left by the real disparity f b / Z.
    disparity = float(td["disparity"])
    assert abs(float(first_left - first_right) - disparity) <= 1.0
    assert abs(float(last_left - last_right) - disparity) <= 1.0


def test_target_rows_follow_the_camera_height():
    env = StereoNavEnv(seed=0, from_pixels=True)
    from tensordict import TensorDict

    pose = torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)
    td = env.reset(TensorDict({"start_pose": pose}, []), set_state=True)
    rows = (td["pixels_left"][..., 0] == 0).any(-1).nonzero().flatten()
    f = env.rig.focal
    # 1 m away, camera 0.10 m up, target 0.15 m tall: rows cy - f 0.05 .. cy + f 0.10.
    assert rows.min().item() == int(120 - f * 0.05)
    assert rows.max().item() == int(120 + f * 0.10)


def test_blocks_at_the_network_resolution_are_the_full_render_downsampled():
    """``StereoRenderer.blocks`` draws each block from the target's edges; it equals the
    320 x 240 render scaled to [0, 1] and averaged over the blocks, for every block shape, on
    poses of a rollout (near, far, lost and caught steps, targets touching the image's edges)
    and on a target behind the rig; the env's ``pixels`` are those blocks."""
    from torchrl_stereonav.envs.render import StereoRenderer
    from torchrl_stereonav.geometry import relative_target_position, target_edges

    env = StereoNavEnv(batch_size=[24], seed=5, pixel_block=(4, 4), privileged_observations=True,
                       foreground=30, background=220)  # fmt: skip
    td = env.rollout(6, break_when_any_done=False)
    pose = torch.cat((td["pose"].reshape(-1, 3), torch.tensor([[2.0, 1.0, -1.5708]], dtype=torch.float64)))
    relative = relative_target_position(pose, torch.tensor([2.0, 2.0], dtype=torch.float64))
    edges, depth = target_edges(env.rig, relative, 0.06), relative[..., 1]
    renderer = StereoRenderer(env.rig, target_height=0.15, background=220, foreground=30)
    left, right = renderer(edges, depth)
    full = torch.stack((left[..., 0], right[..., 0]), dim=-3).double() / 255  # [n, 2, 240, 320]
    for block in ((4, 4), (3, 8), (240, 4), (240, 1), (1, 1)):
        small = renderer.blocks(edges, depth, block)
        assert small.dtype == torch.float32 and small.shape == (pose.shape[0], 2, 240 // block[0], 320 // block[1])
        assert torch.allclose(small.double(), torch.nn.functional.avg_pool2d(full, block), atol=1e-6, rtol=0), block
    assert (full[:-1] < 220 / 255).any(dim=(-1, -2)).all() and not bool((full[-1] < 220 / 255).any())
    assert torch.equal(td["pixels"].reshape(-1, 2, 60, 80), renderer.blocks(edges[:-1], depth[:-1], (4, 4)))


def test_pixels_spec_and_refusals():
    from torchrl.envs import check_env_specs

    env = StereoNavEnv(batch_size=[2, 3], seed=[0, 1], pixel_block=(240, 4), column_features=False)
    check_env_specs(env)
    spec = env.observation_spec["pixels"]
    assert spec.shape == (2, 3, 2, 1, 80) and spec.dtype == torch.float32
    assert "pixels_left" not in env.observation_spec.keys()
    with pytest.raises(ValueError, match="pixel_block .* must divide"):
        StereoNavEnv(pixel_block=(7, 4))
    with pytest.raises(ValueError, match="pixel_block must be None or"):
        StereoNavEnv(pixel_block=(0, 4))
