"""Stereo geometry of the paper: the rig, its conventions and tensor helpers.

The maths of motion and projection is written once, as the kernels of
:mod:`torchrl_stereonav.core.physics`, which the env, the fused loop, the greedy
tests and the oracle call. The helpers here (:func:`relative_target_position`,
:func:`target_edges`, :func:`step_pose`, :func:`columns`, :func:`covered_columns`)
are thin tensor adapters of those kernels, for the renderer, the transforms, plots
and tests; :func:`pseudo_disparity_model`, :func:`estimate_width` and
:func:`equivalent_pseudo_disparity` are the paper's closed-form eqs. 4-6.

Frames and conventions
----------------------
* World: the arena is ``[0, L] x [0, L]`` metres, ``x`` east, ``y`` north; a
  pose is ``(x, y, heading)`` with the heading in radians, counter-clockwise
  from the ``x`` axis, wrapped to ``[-pi, pi)``. The pose is the centre of the
  stereo baseline.
* Rig frame: ``X`` lateral (positive to the robot's right), ``Z`` forward along
  the (parallel) optical axes. The left camera sits at ``X = -b/2``, the right
  one at ``X = +b/2``.
* Image: column coordinate ``u = cx + f X_cam / Z`` (eq. 8), ``cx = width / 2``;
  pixel column ``j`` covers ``[j, j + 1)``. A pixel shows the target when the
  target covers any part of it, so the target occupies columns
  ``floor(u_lo) .. ceil(u_hi) - 1``.

The target is a flat ``W x H`` rectangle that always faces the rig (its plane is
parallel to the image planes). Its imaged width is then exactly ``f W / Z``,
which is the paper's eq. 3 with ``B = f``, and its real disparity is
``f b / Z`` (eq. 3 with ``A = f b``). A vertical cylinder of diameter ``W``
would look the same on the optical axis but up to ~2 px wider at the closest,
most oblique views the task allows; the facing rectangle keeps eqs. 3-6 exact
up to pixel quantisation, which is what the paper's state definition relies on.

With these constants the paper's equations read

* eq. 2: ``d' = x_left - x_right``
* eq. 4: ``d' = f (b - W) / Z``
* eq. 5: ``d'_1 = (b - W_1) d'_2 / (b - W_2)``
* eq. 6: ``W = b (d - d') / d``
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from torchrl_stereonav.core import as_array, physics

__all__ = [
    "INCH",
    "StereoRig",
    "columns",
    "covered_columns",
    "equivalent_pseudo_disparity",
    "equivalent_x_left",
    "estimate_width",
    "pseudo_disparity_model",
    "real_disparity",
    "relative_target_position",
    "step_pose",
    "target_edges",
    "target_rows",
]

INCH = 0.0254
"""One inch in metres (the paper's forward moves are 6, 12 and 24 inches)."""


@dataclass(frozen=True)
class StereoRig:
    """A parallel-axis pinhole stereo pair (the paper's eq. 8).

    Args:
        baseline: distance between the two optical centres, metres (paper: 0.08).
        image_width: image width in pixels (paper: 320).
        image_height: image height in pixels (paper: 240).
        hfov_deg: horizontal field of view in degrees, in ``(0, 180)``. The paper
            does not give it; 60 degrees is a common webcam lens and gives a focal
            length of 277.1 px for 320-px images.
        camera_height: height of the optical axes above the floor, metres.

    Examples:
        >>> rig = StereoRig()
        >>> round(rig.focal, 1), rig.cx, rig.cy
        (277.1, 160.0, 120.0)
    """

    baseline: float = 0.08
    image_width: int = 320
    image_height: int = 240
    hfov_deg: float = 60.0
    camera_height: float = 0.10

    def __post_init__(self) -> None:
        if not _is_number(self.baseline) or not self.baseline > 0:
            raise ValueError(f"baseline must be > 0 metres, got {self.baseline!r}")
        for name in ("image_width", "image_height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int (pixels), got {value!r}")
        if not _is_number(self.hfov_deg) or not 0.0 < self.hfov_deg < 180.0:
            raise ValueError(
                f"hfov_deg must lie in the open interval (0, 180) degrees, got {self.hfov_deg!r}"
            )
        if not _is_number(self.camera_height) or not self.camera_height >= 0:
            raise ValueError(f"camera_height must be >= 0 metres, got {self.camera_height!r}")
        object.__setattr__(
            self, "_focal", (self.image_width / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        )

    @property
    def focal(self) -> float:
        """Focal length in pixels, ``(width / 2) / tan(hfov / 2)``."""
        return self._focal  # type: ignore[attr-defined]

    @property
    def cx(self) -> float:
        """Principal point column (image centre)."""
        return self.image_width / 2

    @property
    def cy(self) -> float:
        """Principal point row (image centre)."""
        return self.image_height / 2


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


# ----------------------------------------------------------------------------- tensor adapters


def _rows(tensor: torch.Tensor, width: int) -> np.ndarray:
    """``[M, width]`` contiguous float64 NumPy rows of a ``[..., width]`` tensor."""
    return as_array(tensor, np.float64, -1, width)


def relative_target_position(pose: torch.Tensor, target_position: torch.Tensor) -> torch.Tensor:
    """Target centre in the rig frame.

    Args:
        pose: ``[..., 3]`` world poses ``(x, y, heading)``.
        target_position: ``[..., 2]`` world target centres ``(x, y)`` (broadcast to the poses).

    Returns:
        ``[..., 2]`` float64: ``(X, Z)``, lateral (positive right) and forward distance.

    Examples:
        >>> pose = torch.tensor([1.0, 2.0, 0.0])            # at (1, 2), facing +x
        >>> relative_target_position(pose, torch.tensor([3.0, 1.5]))
        tensor([0.5000, 2.0000], dtype=torch.float64)
    """
    shape = torch.broadcast_shapes(pose.shape[:-1], target_position.shape[:-1])
    poses = _rows(pose.expand(*shape, 3), 3)
    targets = _rows(target_position.expand(*shape, 2), 2)
    params = np.zeros(physics.NUM_PARAMS)  # only the rig frame is read: edges unused
    seen = physics.project_rows(params, poses, targets)
    return torch.from_numpy(seen[:, :2].copy()).reshape(*shape, 2).to(pose.device)


def target_edges(rig: StereoRig, relative: torch.Tensor, width: float) -> torch.Tensor:
    """Continuous image columns of the target's vertical edges (eq. 8).

    Args:
        rig: the stereo pair.
        relative: ``[..., 2]`` target centre ``(X, Z)`` in the rig frame.
        width: target width ``W`` in metres.

    Returns:
        ``[..., 4]`` float64: ``(u_lo_left, u_hi_left, u_lo_right, u_hi_right)``, the
        target's left and right edge in the left image, then in the right image.

    Examples:
        >>> rig = StereoRig()
        >>> edges = target_edges(rig, torch.tensor([0.0, 1.0]), 0.06)
        >>> [round(v, 2) for v in edges.tolist()]
        [162.77, 179.4, 140.6, 157.23]
    """
    edges = physics.edge_rows(rig.focal, rig.cx, rig.baseline / 2, width / 2, _rows(relative, 2))
    return torch.from_numpy(edges).reshape(*relative.shape[:-1], 4).to(relative.device)


def step_pose(
    pose: torch.Tensor,
    action: torch.Tensor,
    *,
    motion_table: torch.Tensor,
    arena_size: float,
) -> torch.Tensor:
    """Applies one action to a batch of poses: turn, then drive straight, stopping at
    the first wall (the env's motion, not undone on loss).

    Args:
        pose: ``[..., 3]`` poses.
        action: ``[...]`` int64 action indices (already validated).
        motion_table: ``[n_actions, 2]`` heading change and forward distance per action.
        arena_size: side ``L`` of the square arena ``[0, L]^2``.

    Examples:
        >>> table = torch.tensor([[0.1, 0.0], [-0.1, 0.0], [0.0, 1.0]], dtype=torch.float64)
        >>> pose = torch.tensor([[3.5, 1.0, 0.0], [1.0, 1.0, 0.0]], dtype=torch.float64)
        >>> step_pose(pose, torch.tensor([2, 0]), motion_table=table, arena_size=4.0)
        tensor([[4.0000, 1.0000, 0.0000],
                [1.0000, 1.0000, 0.1000]], dtype=torch.float64)
    """
    motion = motion_table.to("cpu", torch.float64)[action.reshape(-1).cpu()]
    moved = physics.advance_rows(_rows(pose, 3), np.ascontiguousarray(motion[:, 0].numpy()),
                                 np.ascontiguousarray(motion[:, 1].numpy()), float(arena_size))  # fmt: skip
    return torch.from_numpy(moved).reshape(pose.shape).to(pose.device)


def columns(u_lo_left: torch.Tensor, u_hi_right: torch.Tensor, *, image_width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(x_left, x_right)`` int64: left-most target column of the left image and
    right-most target column of the right image, clipped to the image.

    Examples:
        >>> columns(torch.tensor([162.77]), torch.tensor([157.23]), image_width=320)
        (tensor([162]), tensor([157]))
    """
    out = physics.column_rows(_rows(u_lo_left, 1)[:, 0].copy(), _rows(u_hi_right, 1)[:, 0].copy(), image_width)
    out = torch.from_numpy(out).to(u_lo_left.device)
    return out[:, 0].reshape(u_lo_left.shape), out[:, 1].reshape(u_lo_left.shape)


def covered_columns(u_lo: torch.Tensor, u_hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """First and last pixel column covered by the interval ``[u_lo, u_hi]``.

    A pixel ``j`` covers ``[j, j + 1)`` and shows the target when the target covers
    any part of it, hence ``floor(u_lo)`` and ``ceil(u_hi) - 1``. Returned as float64
    tensors (not clipped; infinite where the interval is). The measured
    pseudo-disparity ``floor(u_lo_left) - ceil(u_hi_right) + 1`` is then within 1 px
    of the continuous ``f (b - W) / Z``.
    """
    shape = torch.broadcast_shapes(u_lo.shape, u_hi.shape)
    out = physics.covered_rows(_rows(u_lo.expand(shape), 1)[:, 0].copy(), _rows(u_hi.expand(shape), 1)[:, 0].copy())
    out = torch.from_numpy(out).to(u_lo.device)
    return out[:, 0].reshape(shape), out[:, 1].reshape(shape)


def target_rows(
    rig: StereoRig, depth: torch.Tensor, target_height: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """First and last image row covered by a floor-standing target at ``depth``.

    Rows grow downwards (``v = cy - f Y / Z``), clipped to the image. Rows do not
    enter the state; the renderer uses them.
    """
    view = physics.view_params(rig, target_height)
    spans = torch.from_numpy(physics.row_spans(view, _rows(depth, 1)[:, 0].copy())).to(depth.device)
    return spans[:, 0].reshape(depth.shape), spans[:, 1].reshape(depth.shape)


def real_disparity(rig: StereoRig, depth: torch.Tensor | float) -> torch.Tensor | float:
    """Real disparity ``d = f b / Z`` of any target point at ``depth`` (eq. 3, ``A = f b``)."""
    return rig.focal * rig.baseline / depth


def pseudo_disparity_model(
    rig: StereoRig, width: float, depth: torch.Tensor | float
) -> torch.Tensor | float:
    """Continuous pseudo-disparity ``d' = f (b - W) / Z`` (eq. 4, ``A = f b``, ``B = f``)."""
    return rig.focal * (rig.baseline - width) / depth


def estimate_width(
    baseline: float, disparity: torch.Tensor, pseudo_disparity: torch.Tensor
) -> torch.Tensor:
    """Object width from one pair of real and pseudo disparities (eq. 6).

    ``W = A (d - d') / (B d) = b (d - d') / d`` with ``A = f b`` and ``B = f``.

    Examples:
        >>> rig = StereoRig()
        >>> d = torch.tensor(real_disparity(rig, 1.5))
        >>> d_prime = pseudo_disparity_model(rig, 0.06, 1.5)
        >>> round(float(estimate_width(rig.baseline, d, d_prime)), 6)
        0.06
    """
    return baseline * (disparity - pseudo_disparity) / disparity


def _width_gap(width: float | torch.Tensor, baseline: float, min_gap: float) -> torch.Tensor:
    """``b - W`` (float64), refused where ``|b - W| < min_gap``."""
    gap = baseline - torch.as_tensor(width, dtype=torch.float64)
    if bool((gap.abs() < min_gap).any()):
        raise ValueError(
            f"width must differ from the baseline {baseline} m by at least {min_gap} m "
            f"(pseudo-disparity is 0 at every distance when W = b), got width={width!r}"
        )
    return gap


def equivalent_pseudo_disparity(
    pseudo_disparity: torch.Tensor,
    *,
    width: float | torch.Tensor,
    reference_width: float,
    baseline: float,
    min_gap: float = 1e-3,
) -> torch.Tensor:
    """Physically equivalent pseudo-disparity of a reference object (eq. 5).

    Maps ``d'_2`` observed on an object of width ``W_2 = width`` to the ``d'_1``
    that an object of width ``W_1 = reference_width`` would show from the same
    pose: ``d'_1 = (b - W_1) d'_2 / (b - W_2)``.

    Args:
        pseudo_disparity: observed ``d'_2`` (any shape).
        width: ``W_2`` in metres (a float or a tensor broadcasting with the input).
        reference_width: ``W_1`` in metres.
        baseline: ``b`` in metres.
        min_gap: smallest allowed ``|b - W|`` in metres. At ``W = b`` the
            pseudo-disparity is 0 at every distance and carries no depth.

    Raises:
        ValueError: if ``|b - W_2|`` or ``|b - W_1|`` is below ``min_gap``.

    Examples:
        >>> d2 = torch.tensor([4.0])                 # seen on a 3 cm object
        >>> equivalent_pseudo_disparity(d2, width=0.03, reference_width=0.06, baseline=0.08)
        tensor([1.6000])
    """
    gap = _width_gap(width, baseline, min_gap)
    if abs(baseline - reference_width) < min_gap:
        raise ValueError(
            f"reference_width must differ from the baseline {baseline} m by at least "
            f"{min_gap} m, got {reference_width!r}"
        )
    gap = gap.to(device=pseudo_disparity.device)
    if pseudo_disparity.is_floating_point():
        gap = gap.to(pseudo_disparity.dtype)
    return (baseline - reference_width) * pseudo_disparity / gap


def equivalent_x_left(
    x_left: torch.Tensor,
    pseudo_disparity: torch.Tensor,
    *,
    width: float | torch.Tensor,
    reference_width: float,
    baseline: float,
    min_gap: float = 1e-3,
) -> torch.Tensor:
    """The ``x_left`` a reference object would show from the same pose, for a target that
    stands centred where it is (a shift the paper's eqs. 5-6 leave out).

    The left image sees the target's left edge at ``u = cx + (X + b/2 - W/2) f / Z``
    (eq. 8), so at one pose the edges of widths ``W_2`` and ``W_1`` lie
    ``(W_2 - W_1) / 2 * f / Z`` pixels apart, and ``f / Z = d'_2 / (b - W_2)`` (eq. 4):
    ``x_1 = x_2 + (W_2 - W_1) d'_2 / (2 (b - W_2))``. The paper keeps ``x_left``
    (``x_1 = x_2``), which holds only where the object is imaged at its left edge
    wherever its width; here the width changes about its centre. Returns float64 (the
    caller rounds to its grid).

    Examples:
        >>> x2, d2 = torch.tensor([100.0]), torch.tensor([27.0])  # a 3-cm target, 0.5 m ahead
        >>> equivalent_x_left(x2, d2, width=0.03, reference_width=0.06, baseline=0.08).tolist()  # 100 - 0.3 * 27
        [91.9]
    """
    gap = _width_gap(width, baseline, min_gap)
    shift = (torch.as_tensor(width, dtype=torch.float64) - reference_width) / (2 * gap)
    shift = shift.to(device=pseudo_disparity.device)
    return x_left.double() + shift * pseudo_disparity.double()
