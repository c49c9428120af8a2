"""The task's physics as kernels: motion, projection (eqs. 2-8), catch test, starts.

One copy, used by :class:`~torchrl_stereonav.envs.StereoNavEnv`, the fused training
loop, the greedy tests, the oracle and :mod:`torchrl_stereonav.geometry`'s tensor
helpers. Frames and conventions are those of :mod:`torchrl_stereonav.geometry`.

The task's constants travel as one float64 array ``params`` (:func:`task_params`,
indices ``P_*``) and the actions as a ``[A, 2]`` motion table (heading change in
radians, forward metres). Kernels use IEEE division (``error_model="numpy"``): a
target exactly in the camera plane images at infinity instead of raising.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from torchrl_stereonav.core import lock_caches
from torchrl_stereonav.core.rng import uniform

__all__ = ["START_CANDIDATES", "observe_rows", "reset_rows", "step_rows", "task_params", "transition_rows"]

(P_ARENA, P_FOCAL, P_CX, P_HALF_BASELINE, P_HALF_WIDTH, P_IMAGE_WIDTH, P_CATCH_MIN, P_CATCH_MAX,
 P_CATCH_HALF, P_CATCH_REWARD, P_LOST_REWARD, P_MAX_STEPS, P_RANDOM_TARGET, P_MARGIN, P_TARGET_X,
 P_TARGET_Y, P_BASELINE) = range(17)  # fmt: skip
NUM_PARAMS = 17

START_CANDIDATES = 16384
"""Random candidates per start before the sampler gives up (about 1 in 7 is valid in
the paper's set-up, so only a config without valid starts ever gets there)."""

_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi
_KERNEL = dict(cache=True, error_model="numpy")
# Kernels that allocate nothing skip numba's reference counting: a call passing arrays
# would otherwise pay two atomic operations per array (measured 3x on a row's observation).
_LEAF = dict(_KERNEL, _nrt=False)


def task_params(config) -> np.ndarray:
    """The ``params`` array of a :class:`~torchrl_stereonav.envs.StereoNavConfig`."""
    rig = config.rig
    params = np.zeros(NUM_PARAMS, dtype=np.float64)
    params[P_ARENA] = config.arena_size
    params[P_FOCAL] = rig.focal
    params[P_CX] = rig.cx
    params[P_HALF_BASELINE] = rig.baseline / 2
    params[P_HALF_WIDTH] = config.target_width / 2
    params[P_IMAGE_WIDTH] = rig.image_width
    params[P_CATCH_MIN] = config.catch_min_distance
    params[P_CATCH_MAX] = config.catch_max_distance
    params[P_CATCH_HALF] = config.catch_half_width
    params[P_CATCH_REWARD] = config.catch_reward
    params[P_LOST_REWARD] = config.lost_reward
    params[P_MAX_STEPS] = config.max_episode_steps
    params[P_RANDOM_TARGET] = 1.0 if config.random_target else 0.0
    params[P_MARGIN] = config.target_margin
    params[P_TARGET_X], params[P_TARGET_Y] = config.target_position
    params[P_BASELINE] = rig.baseline
    return params


# ----------------------------------------------------------------------------- one pose


@numba.njit(**_LEAF)
def direction(heading):
    """``(cos, sin)`` of a heading, the sine as ``cos(heading - pi/2)``: never exactly 0 (no
    float is an odd multiple of ``pi/2``), so the wall distances of :func:`advance` are
    finite or ``+inf``, never NaN."""
    return math.cos(heading), math.cos(heading - _HALF_PI)


@numba.njit(**_LEAF)
def advance(x, y, heading, cos, sin, turn, distance, arena):
    """One action's motion: turn, then drive straight, stopping at the first wall.

    ``cos``, ``sin``: :func:`direction` of ``heading`` (a pose carries them, so a forward
    move computes no cosine). Returns the new ``(x, y, heading, cos, sin)``, the heading
    wrapped to ``[-pi, pi)``; without a turn the heading is kept as it is.
    """
    if turn != 0.0:
        heading = (heading + turn + math.pi) % _TWO_PI - math.pi
        cos, sin = direction(heading)
    # Distance to the wall ahead along each axis: (L - p) / d where d > 0 and -p / d
    # where d < 0, i.e. (L/2 - p) / d + (L/2) / |d|.
    half = arena / 2
    reach = min((half - x) / cos + half / abs(cos), (half - y) / sin + half / abs(sin))
    travel = min(distance, reach)
    # The clips only remove floating-point overshoot of a stop exactly at a wall.
    x = min(max(x + travel * cos, 0.0), arena)
    y = min(max(y + travel * sin, 0.0), arena)
    return x, y, heading, cos, sin


@numba.njit(**_LEAF)
def image_edges(focal, cx, half_baseline, half_width, lateral, forward):
    """Continuous columns of the target's edges (eq. 8, ``u = cx + f X_cam / Z``):
    ``(u_lo_left, u_hi_left, u_lo_right, u_hi_right)``, the left camera at ``X = -b/2``
    and the right one at ``X = +b/2``; meaningless where ``forward <= 0``."""
    scale = focal / forward
    return (
        cx + (lateral + (half_baseline - half_width)) * scale,
        cx + (lateral + (half_baseline + half_width)) * scale,
        cx + (lateral - (half_baseline + half_width)) * scale,
        cx + (lateral - (half_baseline - half_width)) * scale,
    )


@numba.njit(**_LEAF)
def project(params, x, y, cos, sin, target_x, target_y):
    """What the rig sees of the target from a pose (eq. 8); ``cos``, ``sin``: its heading's
    :func:`direction`.

    Returns ``(lateral, forward, u_lo_left, u_hi_left, u_lo_right, u_hi_right, visible,
    caught)``: the target centre in the rig frame (``X`` right, ``Z`` forward), the
    continuous columns of its edges in the left and right image, whether it is in
    front of the rig and wholly inside both images, and whether its centre is in the
    catch zone. In front of the rig the right image's left edge is the smallest of the
    four edges and the left image's right edge the largest, so two comparisons cover
    all four.
    """
    dx, dy = target_x - x, target_y - y
    lateral, forward = dx * sin - dy * cos, dx * cos + dy * sin
    u_lo_left, u_hi_left, u_lo_right, u_hi_right = image_edges(
        params[P_FOCAL], params[P_CX], params[P_HALF_BASELINE], params[P_HALF_WIDTH], lateral, forward
    )
    visible = forward > 0 and u_lo_right >= 0 and u_hi_left <= params[P_IMAGE_WIDTH]
    caught = params[P_CATCH_MIN] <= forward <= params[P_CATCH_MAX] and abs(lateral) <= params[P_CATCH_HALF]
    return lateral, forward, u_lo_left, u_hi_left, u_lo_right, u_hi_right, visible, caught


@numba.njit(**_LEAF)
def covered(u_lo, u_hi):
    """First and last pixel column covered by ``[u_lo, u_hi]`` (floats): a pixel ``j``
    covers ``[j, j + 1)`` and shows the target when the target covers any part of it,
    hence ``floor(u_lo)`` and ``ceil(u_hi) - 1``."""
    return math.floor(u_lo), math.ceil(u_hi) - 1.0


@numba.njit(**_LEAF)
def clip_column(column, last):
    """A column (float) clipped to ``[0, last]``, as an int (NaN gives 0)."""
    if not column >= 0:
        return 0
    return int(min(column, last))


@numba.njit(**_LEAF)
def columns(u_lo_left, u_hi_right, image_width):
    """``(x_left, x_right)``: the left-most target column of the left image and the
    right-most of the right image (:func:`covered`), clipped to the image (which
    matters only on a catching step, where the target may be too close to image
    wholly). ``x_left - x_right`` is the pseudo-disparity (eq. 2), within 1 px of the
    continuous ``f (b - W) / Z`` (eq. 4)."""
    first, _ = covered(u_lo_left, u_lo_left)
    _, last = covered(u_hi_right, u_hi_right)
    return clip_column(first, image_width - 1), clip_column(last, image_width - 1)


@numba.njit(**_LEAF)
def sample_start(params, key, counter, target_x, target_y):
    """Rejection-samples a start for one robot from the stream ``key`` at ``counter``.

    A candidate is uniform over the arena and headings (3 numbers); the first one
    with the target wholly visible and outside the catch zone is taken. Returns
    ``(x, y, heading, cos, sin, counter, status)``: status 0 found, 1 no candidate saw
    the target, 2 every candidate that saw it was in the catch zone.
    """
    arena = params[P_ARENA]
    seen = False
    for _ in range(START_CANDIDATES):
        x = uniform(key, counter) * arena
        y = uniform(key, counter + 1) * arena
        heading = uniform(key, counter + 2) * _TWO_PI - math.pi
        counter += 3
        cos, sin = direction(heading)
        _, _, _, _, _, _, visible, caught = project(params, x, y, cos, sin, target_x, target_y)
        if visible and not caught:
            return x, y, heading, cos, sin, counter, 0
        seen = seen or visible
    return 0.0, 0.0, 0.0, 1.0, 0.0, counter, 1 if not seen else 2


@numba.njit(**_LEAF)
def sample_target(params, key, counter):
    """An episode's target ``(x, y, counter)``: uniform, ``target_margin`` away from the
    walls (2 numbers) with random targets, else the config's (no number)."""
    if params[P_RANDOM_TARGET] == 0.0:
        return params[P_TARGET_X], params[P_TARGET_Y], counter
    margin = params[P_MARGIN]
    span = params[P_ARENA] - 2 * margin
    return margin + span * uniform(key, counter), margin + span * uniform(key, counter + 1), counter + 2


@numba.njit(**_KERNEL)
def sample_targets(params, keys, counters, robots, rows, target):
    """Targets of the rows where ``rows`` is True (:func:`sample_target`, in row order), in place."""
    for row in range(rows.shape[0]):
        if rows[row]:
            run = row // robots
            target[row, 0], target[row, 1], counters[run] = sample_target(params, keys[run], counters[run])


@numba.njit(**_LEAF)
def reset_row(params, key, counter, row, pose, target, start, steps):
    """Draws row ``row``'s target (:func:`sample_target`) and start; returns ``(counter, status)``."""
    target_x, target_y, counter = sample_target(params, key, counter)
    x, y, heading, cos, sin, counter, status = sample_start(params, key, counter, target_x, target_y)
    if status != 0:
        return counter, status
    pose[row, 0], pose[row, 1], pose[row, 2], pose[row, 3], pose[row, 4] = x, y, heading, cos, sin
    start[row, 0], start[row, 1], start[row, 2] = x, y, heading
    target[row, 0], target[row, 1] = target_x, target_y
    steps[row] = 0
    return counter, 0


@numba.njit(**_LEAF)
def observe_row(params, pose, target, row, physical, column_values, disparity, edges):
    """Writes row ``row``'s observation: ``physical [., 2]`` = (x_left, d'), ``column_values
    [., 3]`` = (x_left, x_right, d'), the real disparity ``f b / Z`` (float32) and the four
    continuous edges with ``Z``. Returns ``(visible, caught)``.

    Poses are ``[N, 5]``: ``(x, y, heading, cos, sin)`` (:func:`direction` of the heading)."""
    seen = project(params, pose[row, 0], pose[row, 1], pose[row, 3], pose[row, 4], target[row, 0], target[row, 1])
    return write_observation(params, seen, row, physical, column_values, disparity, edges)


@numba.njit(**_LEAF)
def write_observation(params, seen, row, physical, column_values, disparity, edges):
    """Writes the observation of a :func:`project` result ``seen`` to row ``row`` (see
    :func:`observe_row`); returns ``(visible, caught)``."""
    _, forward, u_lo_left, u_hi_left, u_lo_right, u_hi_right, visible, caught = seen
    x_left, x_right = columns(u_lo_left, u_hi_right, params[P_IMAGE_WIDTH])
    physical[row, 0], physical[row, 1] = x_left, x_left - x_right
    column_values[row, 0], column_values[row, 1], column_values[row, 2] = x_left, x_right, x_left - x_right
    disparity[row] = params[P_FOCAL] * params[P_BASELINE] / forward
    edges[row, 0], edges[row, 1], edges[row, 2], edges[row, 3] = u_lo_left, u_hi_left, u_lo_right, u_hi_right
    edges[row, 4] = forward
    return visible, caught


@numba.njit(**_LEAF)
def step_row(params, motion, pose, target, steps, row, action, physical, column_values, disparity, edges):
    """Applies ``action`` to row ``row`` (undone when it loses the target) and writes the
    observation after it (:func:`observe_row`).

    Returns ``(reward, lost, caught, truncated)``: +catch_reward when the target's
    centre ends in the catch zone (tested first: the gripper senses the target even
    where the cameras no longer see it whole), lost_reward and the pose put back when
    the target leaves either image, 0 otherwise; truncated at the step cap.
    """
    x, y, heading, cos, sin = advance(pose[row, 0], pose[row, 1], pose[row, 2], pose[row, 3], pose[row, 4],
                                      motion[action, 0], motion[action, 1], params[P_ARENA])  # fmt: skip
    seen = project(params, x, y, cos, sin, target[row, 0], target[row, 1])
    visible, caught = seen[6], seen[7]
    lost = not (caught or visible)
    if lost:
        observe_row(params, pose, target, row, physical, column_values, disparity, edges)
    else:
        pose[row, 0], pose[row, 1], pose[row, 2], pose[row, 3], pose[row, 4] = x, y, heading, cos, sin
        write_observation(params, seen, row, physical, column_values, disparity, edges)
    steps[row] += 1
    truncated = steps[row] >= params[P_MAX_STEPS] and not caught
    reward = params[P_CATCH_REWARD] if caught else (params[P_LOST_REWARD] if lost else 0.0)
    return reward, lost, caught, truncated


# ----------------------------------------------------------------------------- batches


@numba.njit(**_LEAF)
def reset_rows(params, keys, counters, robots, rows, pose, target, start, steps):
    """Restarts the rows where ``rows`` (bool ``[N]``) is True, in row order; row ``n``
    belongs to run ``n // robots`` and draws from that run's stream (``keys``,
    ``counters``, advanced in place). Returns ``(status, row)``: 0, or the failing
    row's status of :func:`sample_start`."""
    for row in range(rows.shape[0]):
        if rows[row]:
            run = row // robots
            counters[run], status = reset_row(params, keys[run], counters[run], row, pose, target, start, steps)
            if status != 0:
                return status, row
    return 0, -1


@numba.njit(**_KERNEL)
def observe_rows(params, pose, target):
    """Observations of every row (see :func:`observe_row`), with ``visible`` and ``caught``."""
    n = pose.shape[0]
    physical = np.empty((n, 2), dtype=np.int64)
    column_values = np.empty((n, 3), dtype=np.int64)
    disparity = np.empty(n, dtype=np.float32)
    edges = np.empty((n, 5), dtype=np.float64)
    visible = np.empty(n, dtype=np.bool_)
    caught = np.empty(n, dtype=np.bool_)
    for row in range(n):
        visible[row], caught[row] = observe_row(params, pose, target, row, physical, column_values, disparity, edges)
    return physical, column_values, disparity, edges, visible, caught


@numba.njit(**_KERNEL)
def step_rows(params, motion, pose, target, steps, action, stepping):
    """One env step of every row where ``stepping`` (bool ``[N]``) is True (TorchRL's
    partial steps: the other rows stand still, reward 0, not lost or terminated).

    Returns the observation arrays of :func:`observe_rows` (without the flags) and
    ``reward`` float32, ``lost``, ``terminated``, ``truncated`` bool ``[N]``.
    """
    n = pose.shape[0]
    reward = np.zeros(n, dtype=np.float32)
    lost = np.zeros(n, dtype=np.bool_)
    terminated = np.zeros(n, dtype=np.bool_)
    truncated = np.zeros(n, dtype=np.bool_)
    physical = np.empty((n, 2), dtype=np.int64)
    column_values = np.empty((n, 3), dtype=np.int64)
    disparity = np.empty(n, dtype=np.float32)
    edges = np.empty((n, 5), dtype=np.float64)
    for row in range(n):
        if stepping[row]:
            r, lost[row], terminated[row], truncated[row] = step_row(params, motion, pose, target, steps, row,
                                                                     action[row], physical, column_values, disparity,
                                                                     edges)  # fmt: skip
            reward[row] = r
        else:
            truncated[row] = steps[row] >= params[P_MAX_STEPS]
            observe_row(params, pose, target, row, physical, column_values, disparity, edges)
    return physical, column_values, disparity, edges, reward, lost, terminated, truncated


@numba.njit(**_KERNEL)
def transition_rows(params, motion, pose, action, target):
    """Each pose ``[M, 3]`` moved by its action (not undone): ``(pose, visible, caught)``.

    For planners and the tensor helpers: the same motion and projection as a step.
    """
    m = pose.shape[0]
    moved = np.empty((m, 3), dtype=np.float64)
    visible = np.empty(m, dtype=np.bool_)
    caught = np.empty(m, dtype=np.bool_)
    for i in range(m):
        a = action[i]
        cos, sin = direction(pose[i, 2])
        x, y, heading, cos, sin = advance(pose[i, 0], pose[i, 1], pose[i, 2], cos, sin, motion[a, 0], motion[a, 1],
                                          params[P_ARENA])  # fmt: skip
        moved[i, 0], moved[i, 1], moved[i, 2] = x, y, heading
        _, _, _, _, _, _, visible[i], caught[i] = project(params, x, y, cos, sin, target[i, 0], target[i, 1])
    return moved, visible, caught


@numba.njit(**_KERNEL)
def project_rows(params, pose, target):
    """``[M, 8]`` float64 ``(lateral, forward, u_lo_left, u_hi_left, u_lo_right, u_hi_right,
    visible, caught)`` of each pose and target (see :func:`project`)."""
    m = pose.shape[0]
    out = np.empty((m, 8), dtype=np.float64)
    for i in range(m):
        cos, sin = direction(pose[i, 2])
        lateral, forward, e0, e1, e2, e3, visible, caught = project(
            params, pose[i, 0], pose[i, 1], cos, sin, target[i, 0], target[i, 1]
        )
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = lateral, forward, e0, e1, e2, e3
        out[i, 6], out[i, 7] = 1.0 if visible else 0.0, 1.0 if caught else 0.0
    return out


@numba.njit(**_KERNEL)
def column_rows(u_lo_left, u_hi_right, image_width):
    """``[M, 2]`` int64 ``(x_left, x_right)`` of each pair of edges (:func:`columns`)."""
    m = u_lo_left.shape[0]
    out = np.empty((m, 2), dtype=np.int64)
    for i in range(m):
        out[i, 0], out[i, 1] = columns(u_lo_left[i], u_hi_right[i], image_width)
    return out


@numba.njit(**_KERNEL)
def covered_rows(u_lo, u_hi):
    """``[M, 2]`` float64 first and last covered pixel of each interval (:func:`covered`),
    not clipped (the renderer masks with them; floats keep infinities finite-safe)."""
    m = u_lo.shape[0]
    out = np.empty((m, 2), dtype=np.float64)
    for i in range(m):
        out[i, 0], out[i, 1] = covered(u_lo[i], u_hi[i])
    return out


@numba.njit(**_KERNEL)
def edge_rows(focal, cx, half_baseline, half_width, relative):
    """``[M, 4]`` edges (:func:`image_edges`) of ``[M, 2]`` rig-frame positions ``(X, Z)``."""
    m = relative.shape[0]
    out = np.empty((m, 4), dtype=np.float64)
    for i in range(m):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = image_edges(
            focal, cx, half_baseline, half_width, relative[i, 0], relative[i, 1]
        )
    return out


@numba.njit(**_KERNEL)
def advance_rows(pose, turn, distance, arena):
    """``[M, 3]`` poses moved by :func:`advance` (``turn``, ``distance``: ``[M]``)."""
    m = pose.shape[0]
    out = np.empty((m, 3), dtype=np.float64)
    for i in range(m):
        cos, sin = direction(pose[i, 2])
        out[i, 0], out[i, 1], out[i, 2], _, _ = advance(pose[i, 0], pose[i, 1], pose[i, 2], cos, sin, turn[i],
                                                        distance[i], arena)  # fmt: skip
    return out


# Indices of the ``view`` array of the image kernels (:func:`view_params`): the rig's rows and the grey levels.
(V_FOCAL, V_CY, V_CAMERA_HEIGHT, V_TARGET_HEIGHT, V_IMAGE_HEIGHT, V_IMAGE_WIDTH, V_BACKGROUND,
 V_FOREGROUND) = range(8)  # fmt: skip


def view_params(rig, target_height: float, background: int = 0, foreground: int = 0) -> np.ndarray:
    """The ``view`` array of a :class:`~torchrl_stereonav.geometry.StereoRig`, the target's
    height and the images' grey levels."""
    return np.array([rig.focal, rig.cy, rig.camera_height, target_height, rig.image_height, rig.image_width,
                     background, foreground], dtype=np.float64)  # fmt: skip


@numba.njit(**_LEAF)
def _clip_row(row, last_row):
    if row != row:  # NaN: a target in the camera plane
        return 0
    return int(min(max(row, 0.0), last_row))


@numba.njit(**_LEAF)
def row_span(view, depth):
    """First and last image row covered by a floor-standing target at ``depth``: rows grow
    downwards (``v = cy - f Y / Z``), covered as columns are (:func:`covered`), clipped to
    the image (NaN to row 0). Meaningless where ``depth <= 0``."""
    scale = view[V_FOCAL] / depth
    top = view[V_CY] - (view[V_TARGET_HEIGHT] - view[V_CAMERA_HEIGHT]) * scale
    first, last = covered(top, view[V_CY] + view[V_CAMERA_HEIGHT] * scale)
    last_row = view[V_IMAGE_HEIGHT] - 1.0
    return _clip_row(first, last_row), _clip_row(last, last_row)


@numba.njit(**_KERNEL)
def row_spans(view, depth):
    """:func:`row_span` of every depth: int64 ``[N, 2]``."""
    out = np.empty((depth.shape[0], 2), dtype=np.int64)
    for n in range(depth.shape[0]):
        out[n, 0], out[n, 1] = row_span(view, depth[n])
    return out


@numba.njit(**_KERNEL)
def block_images(view, edges, rows, columns, out):
    """Both images of each robot at a network's resolution, from the target's edges alone.

    ``edges``: float64 ``[N, 5]``, the four image edges of :func:`image_edges` and the depth.
    ``out[n, camera, i, j]`` (float32 ``[N, 2, height / rows, width / columns]``) is the mean
    grey level, in ``[0, 1]``, of the ``rows x columns`` block ``(i, j)`` of the full image.
    The target covers whole pixels (rows :func:`row_span`, columns :func:`covered`; nothing
    where the depth is not positive), so a block holds (its target rows) x (its target
    columns) target pixels, and only the blocks the rectangle touches differ from the
    background.
    """
    height, width = int(view[V_IMAGE_HEIGHT]), int(view[V_IMAGE_WIDTH])
    base = view[V_BACKGROUND] / 255.0
    scale = (view[V_FOREGROUND] - view[V_BACKGROUND]) / (255.0 * rows * columns)
    for n in range(out.shape[0]):
        out[n] = base
        if not edges[n, 4] > 0:
            continue
        r0, r1 = row_span(view, edges[n, 4])
        for c in range(2):
            first, last = covered(edges[n, 2 * c], edges[n, 2 * c + 1])
            if not (last >= 0 and first <= width - 1):  # off the image (NaN too)
                continue
            c0, c1 = int(max(first, 0.0)), int(min(last, width - 1.0))
            for i in range(r0 // rows, r1 // rows + 1):
                in_rows = min(r1 + 1, (i + 1) * rows) - max(r0, i * rows)
                for j in range(c0 // columns, c1 // columns + 1):
                    in_columns = min(c1 + 1, (j + 1) * columns) - max(c0, j * columns)
                    out[n, c, i, j] = base + scale * (in_rows * in_columns)


@numba.njit(**_KERNEL)
def with_direction(pose):
    """``[M, 5]`` poses ``(x, y, heading, cos, sin)`` of ``[M, 3]`` poses (see :func:`direction`)."""
    m = pose.shape[0]
    out = np.empty((m, 5), dtype=np.float64)
    for i in range(m):
        out[i, 0], out[i, 1], out[i, 2] = pose[i, 0], pose[i, 1], pose[i, 2]
        out[i, 3], out[i, 4] = direction(pose[i, 2])
    return out


lock_caches(globals())  # this module's kernels' cache files, under a lock (see core/__init__.py)
