"""Stereo geometry and motion of the paper, written once for tensors and floats.

Everything the simulator, the renderer, the oracle, the transforms and the tests
need about cameras and motion lives here, so there is exactly one copy of the
maths.

Two layers:

* The *core* (:func:`advance_pose`, :func:`rig_frame`, :func:`image_edges`,
  :func:`visibility`, :func:`catch_test`, :func:`columns`) works component-wise
  (``x``, ``y``, ``heading`` ... as separate values) and takes an ``ops``
  namespace for the few operations that are not Python operators:
  :data:`TENSOR_OPS` for ``[B]`` tensors on any device, :data:`FLOAT_OPS` for
  plain Python floats. The env uses floats for a single robot on the CPU, where
  each torch call would cost microseconds of dispatch for one number, and
  tensors otherwise; both run the very same lines.
* The *tensor API* (:func:`step_pose`, :func:`relative_target_position`,
  :func:`target_edges`, ...) wraps the core for ``[..., k]`` tensors.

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
from types import SimpleNamespace

import torch

__all__ = [
    "FLOAT_OPS",
    "INCH",
    "TENSOR_OPS",
    "StereoRig",
    "advance_pose",
    "catch_test",
    "columns",
    "covered_columns",
    "equivalent_pseudo_disparity",
    "estimate_width",
    "heading_direction",
    "image_edges",
    "in_catch_zone",
    "pseudo_disparity_model",
    "real_disparity",
    "relative_target_position",
    "rig_frame",
    "step_pose",
    "target_edges",
    "target_rows",
    "visibility",
    "visible_in_both",
    "wrap_angle",
]

INCH = 0.0254
"""One inch in metres (the paper's forward moves are 6, 12 and 24 inches)."""

_TWO_PI = 2 * math.pi
_HALF_PI = math.pi / 2


def _float_div(numerator: float, denominator: float) -> float:
    # IEEE semantics, as torch has them, instead of ZeroDivisionError.
    try:
        return numerator / denominator
    except ZeroDivisionError:
        return math.nan if numerator == 0 else math.copysign(math.inf, numerator)


def _torch_cos(value: float) -> float:
    # torch's kernel, not libm's: ``math.cos`` differs from ``torch.cos`` in the last bit
    # for ~0.2% of angles, and one robot on floats must follow exactly the trajectory it
    # would follow as a row of a batch (runs are bit-identical alone and batched).
    return torch.tensor(value, dtype=torch.float64).cos().item()


TENSOR_OPS = SimpleNamespace(
    cos=torch.cos,
    minimum=torch.minimum,
    clip=torch.clamp,
    where=torch.where,
    logical_not=torch.logical_not,
    div=torch.div,
    floor_int=lambda value: torch.floor(value).long(),
    ceil_int=lambda value: torch.ceil(value).long(),
)
"""Core operations on tensors (any shape, any device)."""

FLOAT_OPS = SimpleNamespace(
    cos=_torch_cos,
    minimum=min,
    clip=lambda value, low, high: min(max(value, low), high),
    where=lambda condition, if_true, if_false: if_true if condition else if_false,
    logical_not=lambda value: not value,
    div=_float_div,
    floor_int=math.floor,
    ceil_int=math.ceil,
)
"""Core operations on Python floats (one robot)."""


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


# ----------------------------------------------------------------------------- core


def advance_pose(x, y, heading, turn, distance, *, arena_size: float, ops=TENSOR_OPS):
    """One action's motion: turn, then drive straight, stopping at the first wall.

    Args:
        x, y, heading: the pose (floats or same-shape tensors).
        turn: heading change, radians (positive = counter-clockwise = left).
        distance: forward distance, metres, driven along the *new* heading.
        arena_size: side ``L`` of the arena ``[0, L]^2``.
        ops: :data:`TENSOR_OPS` or :data:`FLOAT_OPS`.

    Returns:
        ``(x, y, heading, cos, sin)``: the new pose and its heading's direction.
        ``sin`` is computed as ``cos(heading - pi/2)`` so that neither component
        is ever exactly 0 (no float is an odd multiple of ``pi/2``), which keeps
        the wall distances below finite or ``+inf``, never ``nan``.

    Examples:
        >>> advance_pose(3.5, 1.0, 0.0, 0.0, 1.0, arena_size=4.0, ops=FLOAT_OPS)[:3]
        (4.0, 1.0, 0.0)
    """
    heading = wrap_angle(heading + turn)
    cos, sin = heading_direction(heading, ops=ops)
    # Distance to the wall ahead along each axis: (L - p) / d where d > 0 and
    # -p / d where d < 0, i.e. (L/2 - p) / d + (L/2) / |d|.
    half = arena_size / 2
    reach_x = (half - x) / cos + half / abs(cos)
    reach_y = (half - y) / sin + half / abs(sin)
    travel = ops.minimum(distance, ops.minimum(reach_x, reach_y))
    # The clip only removes floating-point overshoot of a stop exactly at a wall.
    x = ops.clip(x + travel * cos, 0.0, arena_size)
    y = ops.clip(y + travel * sin, 0.0, arena_size)
    return x, y, heading, cos, sin


def rig_frame(x, y, cos, sin, target_x, target_y):
    """Target centre in the rig frame: ``(X, Z)``, lateral (right +) and forward."""
    dx, dy = target_x - x, target_y - y
    return dx * sin - dy * cos, dx * cos + dy * sin


def image_edges(lateral, forward, *, rig: StereoRig, width: float, ops=TENSOR_OPS):
    """Continuous columns of the target's edges (eq. 8).

    Returns:
        ``(u_lo_left, u_hi_left, u_lo_right, u_hi_right)``: the target's left and
        right edge in the left image, then in the right image. Meaningless where
        ``forward <= 0``.
    """
    scale = ops.div(rig.focal, forward)
    half_b, half_w = rig.baseline / 2, width / 2
    return (
        rig.cx + (lateral + (half_b - half_w)) * scale,
        rig.cx + (lateral + (half_b + half_w)) * scale,
        rig.cx + (lateral - (half_b + half_w)) * scale,
        rig.cx + (lateral - (half_b - half_w)) * scale,
    )


def visibility(forward, u_hi_left, u_lo_right, *, image_width: int):
    """Whether the target is in front of the rig and wholly inside both images.

    Only then can ``x_left`` and ``x_right`` be measured; the paper's -1000
    penalty is for losing this. In front of the rig the right image's left edge
    is the smallest of the four edges and the left image's right edge the
    largest (they differ by the real disparity ``f b / Z > 0``), so two
    comparisons cover all four.
    """
    return (forward > 0) & (u_lo_right >= 0) & (u_hi_left <= image_width)


def catch_test(lateral, forward, *, min_distance: float, max_distance: float, half_width: float):
    """Whether the target centre lies in the gripper's catch zone (a rig-frame box)."""
    return (forward >= min_distance) & (forward <= max_distance) & (abs(lateral) <= half_width)


def columns(u_lo_left, u_hi_right, *, image_width: int, ops=TENSOR_OPS):
    """``(x_left, x_right)``: left-most target column of the left image and
    right-most target column of the right image, clipped to the image.

    The clip matters only where the target is not wholly visible (the catching
    step); elsewhere the columns are already inside.
    """
    last = image_width - 1
    x_left, _ = covered_columns(u_lo_left, u_lo_left, ops=ops)
    _, x_right = covered_columns(u_hi_right, u_hi_right, ops=ops)
    return ops.clip(x_left, 0, last), ops.clip(x_right, 0, last)


# ----------------------------------------------------------------------------- tensor API


def wrap_angle(angle):
    """Wraps angles (radians, floats or tensors) to ``[-pi, pi)``."""
    return (angle + math.pi) % _TWO_PI - math.pi


def heading_direction(heading, *, ops=TENSOR_OPS):
    """``(cos, sin)`` of a heading, ``sin`` as ``cos(heading - pi/2)``: never exactly 0
    (no float is an odd multiple of ``pi/2``), which the wall test relies on."""
    return ops.cos(heading), ops.cos(heading - _HALF_PI)


def relative_target_position(pose: torch.Tensor, target_position: torch.Tensor) -> torch.Tensor:
    """Target centre in the rig frame.

    Args:
        pose: ``[..., 3]`` world poses ``(x, y, heading)``.
        target_position: ``[..., 2]`` world target centres ``(x, y)``.

    Returns:
        ``[..., 2]``: ``(X, Z)``, lateral (positive right) and forward distance.

    Examples:
        >>> pose = torch.tensor([1.0, 2.0, 0.0])            # at (1, 2), facing +x
        >>> relative_target_position(pose, torch.tensor([3.0, 1.5]))
        tensor([0.5000, 2.0000])
    """
    cos, sin = heading_direction(pose[..., 2])
    lateral, forward = rig_frame(
        pose[..., 0], pose[..., 1], cos, sin, target_position[..., 0], target_position[..., 1]
    )
    return torch.stack((lateral, forward), dim=-1)


def target_edges(rig: StereoRig, relative: torch.Tensor, width: float) -> torch.Tensor:
    """Continuous image columns of the target's vertical edges (eq. 8).

    Args:
        rig: the stereo pair.
        relative: ``[..., 2]`` target centre ``(X, Z)`` in the rig frame.
        width: target width ``W`` in metres.

    Returns:
        ``[..., 4]``: see :func:`image_edges`.

    Examples:
        >>> rig = StereoRig()
        >>> edges = target_edges(rig, torch.tensor([0.0, 1.0]), 0.06)
        >>> [round(v, 2) for v in edges.tolist()]
        [162.77, 179.4, 140.6, 157.23]
    """
    edges = image_edges(relative[..., 0], relative[..., 1], rig=rig, width=width)
    return torch.stack(edges, dim=-1)


def visible_in_both(rig: StereoRig, relative: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """:func:`visibility` for ``[..., 2]`` relative positions and ``[..., 4]`` edges."""
    return visibility(
        relative[..., 1], edges[..., 1], edges[..., 2], image_width=rig.image_width
    )


def in_catch_zone(
    relative: torch.Tensor, *, min_distance: float, max_distance: float, half_width: float
) -> torch.Tensor:
    """:func:`catch_test` for ``[..., 2]`` relative positions."""
    return catch_test(
        relative[..., 0],
        relative[..., 1],
        min_distance=min_distance,
        max_distance=max_distance,
        half_width=half_width,
    )


def step_pose(
    pose: torch.Tensor,
    action: torch.Tensor,
    *,
    motion_table: torch.Tensor,
    arena_size: float,
) -> torch.Tensor:
    """Applies one action to a batch of poses (:func:`advance_pose` on tensors).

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
    motion = motion_table[action]
    x, y, heading, _, _ = advance_pose(
        pose[..., 0], pose[..., 1], pose[..., 2], motion[..., 0], motion[..., 1],
        arena_size=arena_size,
    )  # fmt: skip
    return torch.stack((x, y, heading), dim=-1)


def covered_columns(u_lo, u_hi, *, ops=TENSOR_OPS):
    """First and last pixel column covered by the interval ``[u_lo, u_hi]``.

    A pixel ``j`` covers ``[j, j + 1)`` and shows the target when the target
    covers any part of it, hence ``floor(u_lo)`` and ``ceil(u_hi) - 1``.
    Returned as int64 (ints on floats). The measured pseudo-disparity
    ``floor(u_lo_left) - ceil(u_hi_right) + 1`` is then within 1 px of the
    continuous ``f (b - W) / Z``.
    """
    return ops.floor_int(u_lo), ops.ceil_int(u_hi) - 1


def target_rows(
    rig: StereoRig, depth: torch.Tensor, target_height: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """First and last image row covered by a floor-standing target at ``depth``.

    Rows grow downwards (``v = cy - f Y / Z``), clipped to the image. Rows do not
    enter the state; the renderer uses them.
    """
    scale = rig.focal / depth
    top = rig.cy - (target_height - rig.camera_height) * scale
    bottom = rig.cy + rig.camera_height * scale
    first, last = covered_columns(top, bottom)
    return first.clamp(0, rig.image_height - 1), last.clamp(0, rig.image_height - 1)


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
    gap = baseline - torch.as_tensor(width, dtype=torch.float64)
    if bool((gap.abs() < min_gap).any()):
        raise ValueError(
            f"width must differ from the baseline {baseline} m by at least {min_gap} m "
            f"(pseudo-disparity is 0 at every distance when W = b), got width={width!r}"
        )
    if abs(baseline - reference_width) < min_gap:
        raise ValueError(
            f"reference_width must differ from the baseline {baseline} m by at least "
            f"{min_gap} m, got {reference_width!r}"
        )
    gap = gap.to(device=pseudo_disparity.device)
    if pseudo_disparity.is_floating_point():
        gap = gap.to(pseudo_disparity.dtype)
    return (baseline - reference_width) * pseudo_disparity / gap
