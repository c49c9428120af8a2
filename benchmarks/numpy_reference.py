"""A vectorized-numpy implementation of one StereoNavEnv step: the speed reference.

It does the same work as ``StereoNavEnv._step`` for a batch of robots (motion
with wall stops, projection, visibility and catch tests, undo on loss, the
observation columns, reward and done flags, optionally both images), written
the way a careful numpy user would, with no framework around it. It is kept
here, not in the package, because its only job is to be measured against.
"""

from __future__ import annotations

import math

import numpy as np

from torchrl_stereonav.envs.stereo_nav import StereoNavConfig, motion_table


class NumpyStereoNav:
    """Batched numpy twin of StereoNavEnv's step (no resets: the benchmark never needs one)."""

    def __init__(self, config: StereoNavConfig, pose: np.ndarray, target: np.ndarray) -> None:
        self.config, self.rig = config, config.rig
        self.motion = motion_table(config).numpy()
        half_b, half_w = self.rig.baseline / 2, config.target_width / 2
        # X offsets of the target's edges seen from the left and right cameras.
        self.offsets = np.array([half_b - half_w, half_b + half_w, -half_b - half_w, -half_b + half_w])
        self.pose, self.target = pose.astype(np.float64), target.astype(np.float64)
        self.steps = np.zeros(len(pose), dtype=np.int64)
        self.columns = np.arange(config.image_width)
        self.rows = np.arange(config.image_height)
        self.relative, self.edges = self._project(self.pose)

    def _project(self, pose):
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        dx, dy = self.target[:, 0] - pose[:, 0], self.target[:, 1] - pose[:, 1]
        relative = np.stack((dx * s - dy * c, dx * c + dy * s), axis=-1)
        edges = self.rig.cx + (relative[:, :1] + self.offsets) * (self.rig.focal / relative[:, 1:])
        return relative, edges

    def step(self, action: np.ndarray) -> dict[str, np.ndarray]:
        cfg, rig = self.config, self.rig
        if action.min() < 0 or action.max() >= cfg.num_actions:
            raise ValueError("action out of range")
        motion = self.motion[action]
        heading = np.remainder(self.pose[:, 2] + motion[:, 0] + math.pi, 2 * math.pi) - math.pi
        direction = np.stack((np.cos(heading), np.sin(heading)), axis=-1)
        position = self.pose[:, :2]
        half = cfg.arena_size / 2
        limit = (half - position) / direction + half / np.abs(direction)
        travel = np.minimum(motion[:, 1], limit.min(axis=-1))
        new_position = np.clip(position + travel[:, None] * direction, 0.0, cfg.arena_size)
        new_pose = np.concatenate((new_position, heading[:, None]), axis=-1)
        relative, edges = self._project(new_pose)
        visible = (np.abs(edges - rig.image_width / 2) <= rig.image_width / 2).all(-1)
        visible &= relative[:, 1] > 0
        caught = (
            (relative[:, 1] >= cfg.catch_min_distance)
            & (relative[:, 1] <= cfg.catch_max_distance)
            & (np.abs(relative[:, 0]) <= cfg.catch_half_width)
        )
        lost = ~(caught | visible)
        keep = lost[:, None]
        self.pose = np.where(keep, self.pose, new_pose)
        self.relative = np.where(keep, self.relative, relative)
        self.edges = np.where(keep, self.edges, edges)
        self.steps = self.steps + 1
        last = cfg.image_width - 1
        x_left = np.clip(np.floor(self.edges[:, 0]).astype(np.int64), 0, last)
        x_right = np.clip(np.ceil(self.edges[:, 3]).astype(np.int64) - 1, 0, last)
        pseudo_disparity = x_left - x_right
        out = {
            "x_left": x_left,
            "x_right": x_right,
            "pseudo_disparity": pseudo_disparity,
            "disparity": (rig.focal * rig.baseline / self.relative[:, 1]).astype(np.float32),
            "physical_state": np.stack((x_left, pseudo_disparity), axis=-1),
            "lost": lost,
            "reward": np.where(caught, cfg.catch_reward, np.where(lost, cfg.lost_reward, 0.0))
            .astype(np.float32)[:, None],
            "terminated": caught[:, None],
        }
        if cfg.privileged_observations:
            out["pose"] = self.pose
        out["truncated"] = (self.steps >= cfg.max_episode_steps)[:, None] & ~out["terminated"]
        out["done"] = out["terminated"] | out["truncated"]
        if cfg.from_pixels:
            out["pixels_left"], out["pixels_right"] = self._render()
        return out

    def _render(self):
        cfg, rig = self.config, self.rig
        scale = rig.focal / self.relative[:, 1]
        top = np.floor(rig.cy - (cfg.target_height - rig.camera_height) * scale)
        bottom = np.ceil(rig.cy + rig.camera_height * scale) - 1
        rows = (self.rows >= top[:, None]) & (self.rows <= bottom[:, None])
        step = np.uint8((cfg.foreground - cfg.background) % 256)
        images = []
        for lo, hi in ((0, 1), (2, 3)):
            first, last = np.floor(self.edges[:, lo]), np.ceil(self.edges[:, hi]) - 1
            cols = (self.columns >= first[:, None]) & (self.columns <= last[:, None])
            plane = (rows[:, :, None] & cols[:, None, :]).astype(np.uint8)
            plane *= step
            plane += np.uint8(cfg.background)
            images.append(np.repeat(plane[..., None], 3, axis=-1))
        return images[0], images[1]
