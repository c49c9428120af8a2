"""The paper's simulated stereo navigation task as a batched TorchRL environment."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_stereonav import geometry
from torchrl_stereonav._checks import check_tensor, checked_device, is_seed
from torchrl_stereonav.core import as_array, physics
from torchrl_stereonav.core.arrays import EnvArrays
from torchrl_stereonav.core.rng import START_PROBE_STREAM, START_STREAM, stream_keys
from torchrl_stereonav.envs.render import StereoRenderer

__all__ = ["ACTION_NAMES", "COLUMN_FEATURES", "DISPARITY_SCALE", "StereoNavConfig", "StereoNavEnv", "motion_table",
           "scale_physical_state"]

ACTION_NAMES = ("turn_left", "turn_right", "forward_6in", "forward_12in", "forward_24in")
"""Names of the default actions, by index."""

_INTEGER_DTYPES = (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)
# Rewards beyond this are refused: they are float32 in the reward spec and sums of
# discounted rewards over 10^4 steps must stay finite in float64.
_MAX_REWARD = 1e30
_REAL_FIELDS = (
    "arena_size", "target_width", "target_height", "baseline", "hfov_deg", "camera_height", "turn_deg",
    "catch_min_distance", "catch_max_distance", "catch_half_width", "catch_reward", "lost_reward",
    "target_margin",
)  # fmt: skip
COLUMN_FEATURES = ("x_left", "x_right", "pseudo_disparity", "disparity")
"""The observation entries that ``StereoNavConfig(column_features=False)`` leaves out."""

DISPARITY_SCALE = 32.0
"""Pixels of d' per unit of a network's input. In the default task d' runs from about 1 px
(the arena's far corner) to 55 px (the catch zone's near edge, 0.10 m), so the scaled d' stays
within [0, 2] where the robot can be, on the order of the scaled x_left's [-1, 1]."""


def scale_physical_state(physical_state: torch.Tensor, image_width: int,
                         disparity_scale: float = DISPARITY_SCALE) -> torch.Tensor:  # fmt: skip
    """``(x_left, d')`` (any dtype, ``[..., 2]``) as float32 ``(x_left to [-1, 1], d' / disparity_scale)``:
    the ``observation`` of ``StereoNavConfig(float_observation=True)`` and of
    :class:`~torchrl_stereonav.neural.FloatObservation`.

    Examples:
        >>> scale_physical_state(torch.tensor([[0, 32], [319, -16]]), 320).tolist()
        [[-1.0, 1.0], [1.0, -0.5]]
    """
    x = physical_state[..., 0].to(torch.float32) * (2.0 / (image_width - 1)) - 1.0
    d = physical_state[..., 1].to(torch.float32) / disparity_scale
    return torch.stack((x, d), dim=-1)


@dataclass(frozen=True)
class StereoNavConfig:
    """Everything that defines the task. Defaults are the paper's set-up (section 3).

    Where the paper is silent the choice is documented on the field.

    Attributes:
        arena_size: side of the square arena, metres (paper: 4 x 4 m).
        target_width: target width ``W``, metres (paper: 6 cm).
        target_height: target height, metres (paper: 15 cm).
        baseline: stereo baseline ``b``, metres (paper: 8 cm).
        image_width: pixels (paper: 320).
        image_height: pixels (paper: 240).
        hfov_deg: horizontal field of view, degrees, in (0, 180). Not in the paper;
            60 degrees (f = 277.1 px) is a typical small-robot camera.
        camera_height: height of the optical axes above the floor, metres. Not in
            the paper ("front-top of the robot"); 10 cm keeps the 15-cm target
            wholly in the image rows down to 0.3 m. Rows never enter the state.
        turn_deg: heading change of actions 0 (left) and 1 (right), degrees (paper: 3).
        forward_inches: distances of the forward actions 2, 3, 4 (paper: 6, 12, 24 in).
        catch_min_distance: nearest depth ``Z`` of the gripper's catch zone, metres
            (0.10). The zone is a box in the rig frame that the target's centre must
            be in: ``min <= Z <= max`` ahead of the baseline and ``|X| <= half_width``
            sideways. Not in the paper. Defaults: 0.10-0.30 m ahead, +-5 cm, i.e.
            jaws opening to 16 cm around a 6-cm target, reaching 30 cm. The zone is
            deeper (20 cm) than the shortest move (15.24 cm) and closer than
            30 cm needs the target within ~1 degree of the axis; together with the
            visibility rule this leaves no dead ends (see :class:`StereoNavEnv`).
        catch_max_distance: farthest depth ``Z`` of the catch zone, metres (0.30).
        catch_half_width: half width ``|X|`` of the catch zone, metres (0.05).
        catch_reward: reward for catching (paper: +1000); the episode terminates.
        lost_reward: reward when the target leaves either image (paper: -1000);
            the action is undone and the episode goes on.
        max_episode_steps: truncation cap. Not in the paper; 200 steps is ~25x the
            oracle's mean from random starts.
        target_position: world ``(x, y)`` of the target when ``random_target`` is
            False (default: the arena centre).
        random_target: draw the target uniformly per episode, ``target_margin``
            away from the walls.
        target_margin: wall clearance of random targets, metres.
        from_pixels: also emit ``pixels_left`` / ``pixels_right``.
        pixel_block: also emit ``pixels``, both images at a network's resolution: float32
            ``[2, H / rows, W / columns]`` (left, right), grey levels in ``[0, 1]``, each the
            mean of a ``(rows, columns)`` block of the full image, drawn directly from the
            target's edges (:meth:`~torchrl_stereonav.envs.StereoRenderer.blocks`; equal to
            the full render through ``ToTensorImage`` and ``avg_pool2d``). ``(4, 4)`` gives
            60 x 80 images; ``(image_height, 1)`` the column profile, which keeps every column
            (x_left and x_right exactly) and the target's height as the covered share of
            each column. None (default): no ``pixels``. Independent of ``from_pixels``.
        column_features: emit ``x_left``, ``x_right``, ``pseudo_disparity`` and
            ``disparity`` besides ``physical_state`` (default). False leaves
            ``physical_state`` and ``lost``: what the tabular learner reads. TorchRL's ``step`` and ``step_mdp`` pay per entry,
            so this makes a one-robot step cheaper (``benchmarks/learner.py`` measures
            the learning loop both ways). :class:`~torchrl_stereonav.transforms.WidthEquivalence`
            needs the columns.
        privileged_observations: also emit the robot's current ``pose`` as an
            observation, every step (default False); the oracle policy and
            ground-truth plots turn it on. The episode's ``start_pose`` and
            ``target_position`` are always in the data (see :class:`StereoNavEnv`).
        float_observation: also emit ``observation``, float32 ``[2]``: ``physical_state``
            scaled for a network (:func:`scale_physical_state`: x_left to [-1, 1], d' / 32),
            what TorchRL's actors and losses read. It costs a fraction of the same through a
            transform (:class:`~torchrl_stereonav.neural.FloatObservation`, for pipelines
            whose ``physical_state`` comes from a transform): 0.75 against 1.98 ms a step of
            ``[32, 8]`` robots with ``step_and_maybe_reset`` on a 2-core CPU. Rewards are the
            config's; a network learner scales them (``catch_reward=1, lost_reward=-1``).
        background: grey level (0-255) of the rendered background.
        foreground: grey level (0-255) of the rendered target.
    """

    arena_size: float = 4.0
    target_width: float = 0.06
    target_height: float = 0.15
    baseline: float = 0.08
    image_width: int = 320
    image_height: int = 240
    hfov_deg: float = 60.0
    camera_height: float = 0.10
    turn_deg: float = 3.0
    forward_inches: tuple[float, ...] = (6.0, 12.0, 24.0)
    catch_min_distance: float = 0.10
    catch_max_distance: float = 0.30
    catch_half_width: float = 0.05
    catch_reward: float = 1000.0
    lost_reward: float = -1000.0
    max_episode_steps: int = 200
    target_position: tuple[float, float] = (2.0, 2.0)
    random_target: bool = False
    target_margin: float = 0.5
    from_pixels: bool = False
    pixel_block: tuple[int, int] | None = None
    column_features: bool = True
    privileged_observations: bool = False
    float_observation: bool = False
    background: int = 200
    foreground: int = 0
    _rig: geometry.StereoRig = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("forward_inches", "target_position"):
            value = getattr(self, name)
            try:
                if isinstance(value, (str, bytes)) or any(isinstance(v, bool) for v in value):
                    raise TypeError
                object.__setattr__(self, name, tuple(float(v) for v in value))
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a sequence of numbers, got {value!r}") from None
        for name in _REAL_FIELDS:  # non-finite values (inf, NaN) are refused where read
            value = getattr(self, name)
            if not geometry._is_number(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        positive = (
            "arena_size", "target_width", "target_height", "turn_deg",
            "catch_max_distance", "catch_half_width",
        )  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be a positive number, got {getattr(self, name)!r}")
        # StereoRig validates baseline, image sizes, hfov_deg and camera_height.
        rig = geometry.StereoRig(
            baseline=self.baseline,
            image_width=self.image_width,
            image_height=self.image_height,
            hfov_deg=self.hfov_deg,
            camera_height=self.camera_height,
        )
        object.__setattr__(self, "_rig", rig)
        if not self.target_width < self.baseline:
            raise ValueError(
                f"target_width ({self.target_width}) must be smaller than baseline ({self.baseline}): "
                "the pseudo-disparity d' = f (b - W) / Z (eq. 4) is then positive and shrinks with "
                "distance; with W >= b it is never positive and the static map's logarithmic d' "
                "regions collapse into one"
            )
        # d' of a centred target at the catch zone's far edge, where the policy must tell
        # "close enough" from "not yet": below one pixel, d' cannot tell distances apart.
        near = rig.focal * (self.baseline - self.target_width) / self.catch_max_distance
        if near < 1.0:
            raise ValueError(
                f"the pseudo-disparity at catch_max_distance ({self.catch_max_distance} m) would be "
                f"{near:.3g} px < 1 px (f = {rig.focal:.3g} px from image_width={self.image_width} and "
                f"hfov_deg={self.hfov_deg}, b - W = {self.baseline - self.target_width:.3g} m): d' could not "
                "tell distances apart; use a narrower hfov_deg, a wider image_width or a target_width "
                "further below baseline"
            )
        if not self.turn_deg < 180:
            raise ValueError(f"turn_deg must lie in (0, 180), got {self.turn_deg!r}")
        if not self.forward_inches or any(not (v > 0 and math.isfinite(v)) for v in self.forward_inches):
            raise ValueError(
                f"forward_inches must be a non-empty tuple of positive distances, "
                f"got {self.forward_inches!r}"
            )
        if not 0 <= self.catch_min_distance < self.catch_max_distance:
            raise ValueError(
                "catch zone needs 0 <= catch_min_distance < catch_max_distance, got "
                f"{self.catch_min_distance!r} and {self.catch_max_distance!r}"
            )
        if not 0 < self.catch_reward <= _MAX_REWARD or not -_MAX_REWARD <= self.lost_reward < 0:
            raise ValueError(
                f"catch_reward must lie in (0, {_MAX_REWARD:g}] and lost_reward in [-{_MAX_REWARD:g}, 0) "
                f"(rewards are float32 and Q values float64 sums of them), got {self.catch_reward!r} "
                f"and {self.lost_reward!r}"
            )
        if isinstance(self.max_episode_steps, bool) or not isinstance(self.max_episode_steps, int):
            raise ValueError(f"max_episode_steps must be an int, got {self.max_episode_steps!r}")
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps!r}")
        if not 0 <= self.target_margin < self.arena_size / 2:
            raise ValueError(
                f"target_margin must lie in [0, arena_size / 2), got {self.target_margin!r}"
            )
        if len(self.target_position) != 2 or not all(
            0 <= v <= self.arena_size for v in self.target_position
        ):
            raise ValueError(
                f"target_position must be (x, y) inside [0, {self.arena_size}]^2, "
                f"got {self.target_position!r}"
            )
        if self.pixel_block is not None:
            block = self.pixel_block
            if (isinstance(block, (str, bytes)) or not hasattr(block, "__len__") or len(block) != 2
                    or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in block)):  # fmt: skip
                raise ValueError(f"pixel_block must be None or (rows, columns), two ints >= 1, got {block!r}")
            object.__setattr__(self, "pixel_block", tuple(block))
            if self.image_height % block[0] or self.image_width % block[1]:
                raise ValueError(f"pixel_block {tuple(block)} must divide the {self.image_height} x "
                                 f"{self.image_width} images (image_height, image_width)")  # fmt: skip
        for name in ("from_pixels", "random_target", "column_features", "privileged_observations", "float_observation"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("background", "foreground"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
                raise ValueError(f"{name} must be an int grey level in [0, 255], got {value!r}")
        if self.background == self.foreground:
            raise ValueError("background and foreground must differ, or the target is invisible")

    @property
    def rig(self) -> geometry.StereoRig:
        """The stereo pair these settings describe."""
        return self._rig

    @property
    def num_actions(self) -> int:
        """Two turns plus one action per forward distance."""
        return 2 + len(self.forward_inches)

    def replace(self, **changes) -> StereoNavConfig:
        """A copy with some fields changed; unknown names raise ``TypeError``."""
        allowed = {f.name for f in dataclasses.fields(self) if f.init}
        unknown = sorted(set(changes) - allowed)
        if unknown:
            raise TypeError(
                f"unknown StereoNavConfig field(s) {unknown}; allowed: {sorted(allowed)}"
            )
        return dataclasses.replace(self, **changes)

def motion_table(config: StereoNavConfig) -> torch.Tensor:
    """``[num_actions, 2]`` float64 (heading change in radians, forward metres) per action.

    Examples:
        >>> motion_table(StereoNavConfig())[[0, 4]]
        tensor([[0.0524, 0.0000],
                [0.0000, 0.6096]], dtype=torch.float64)
    """
    turn = math.radians(config.turn_deg)
    rows = [(turn, 0.0), (-turn, 0.0)] + [(0.0, v * geometry.INCH) for v in config.forward_inches]
    return torch.tensor(rows, dtype=torch.float64)


class StereoNavEnv(EnvBase):
    """A robot with a stereo pair must catch a small target (Zhou et al., section 3).

    The robot lives in a 4 x 4 m arena and sees the target (6 cm wide, 15 cm
    tall) with two parallel pinhole cameras 8 cm apart (320 x 240 images). The
    learner's state is the paper's ``(x_left, d')`` (eq. 7): the left-most target
    column in the left image and the pseudo-disparity ``x_left - x_right``
    (eq. 2). The physics are the kernels of :mod:`torchrl_stereonav.core.physics`
    (conventions in :mod:`torchrl_stereonav.geometry`); the env is their TorchRL adapter.

    The env is stateful and batched: ``batch_size`` is ``()``, ``[B]`` or
    ``[R, B]`` and every row is an independent robot. With ``[R, B]`` the leading
    dimension holds *runs*: run ``r`` draws its starts (and random targets) from
    its own counter-based stream (:mod:`torchrl_stereonav.core.rng`, keyed by
    ``seed[r]``), so its robots see exactly what a ``[B]`` env seeded with
    ``seed[r]`` sees, whatever the other runs do (the learner's runs-as-a-batch
    design, see :class:`~torchrl_stereonav.training.OnlineTrainer`). Its outputs
    live on any device; the simulation itself runs on the CPU (NumPy arrays
    stepped by compiled kernels), and its outputs are moved to ``device``.

    Observation:
        ========================  =======  ========  =================  ==========================================
        key                       dtype    shape     range              meaning
        ========================  =======  ========  =================  ==========================================
        ``x_left``                int64    ``[]``    ``[0, W-1]``       left-most target column, left image
        ``x_right``               int64    ``[]``    ``[0, W-1]``       right-most target column, right image
        ``pseudo_disparity``      int64    ``[]``    ``[-(W-1), W-1]``  ``x_left - x_right`` (eq. 2)
        ``disparity``             float32  ``[]``    ``> 0``            real disparity ``f b / Z`` of the target
        ``physical_state``        int64    ``[2]``   as above           ``(x_left, pseudo_disparity)``
        ``observation``           float32  ``[2]``   about [-1, 2]      ``physical_state`` scaled for networks, only
                                                                        with ``float_observation``
        ``lost``                  bool     ``[]``                       last action lost the target; undone
        ``pose``                  float64  ``[3]``   arena, ``[-pi,pi)``  robot ``(x, y, heading)``, only with
                                                                        ``privileged_observations``
        ``pixels_left``/``_right``  uint8  ``[H,W,3]``  0-255           images, only with ``from_pixels``
        ``pixels``                float32  ``[2,h,w]``  0-1             both images in blocks, only with
                                                                        ``pixel_block``
        ========================  =======  ========  =================  ==========================================

        The first four are left out with ``column_features=False``. On the
        catching step the target may be too close to image wholly; the columns
        are then clipped to the image (a terminal observation is never
        bootstrapped from).

    Episode state (in ``state_spec`` and in the observation spec, emitted by every
    reset and step):
        ``start_pose`` (float64 ``[3]``), the pose the episode started from, and
        ``target_position`` (float64 ``[2]``), the episode's target: the
        simulator's ground truth, for given starts, the oracle's plans and
        evaluation. Like a Gym info dict, they are outputs, not inputs for a
        learner: feed a network named keys (``CatTensors(in_keys=[...])``, never the
        lazy "every 1-d observation"). Being observation entries, they come back
        through the buffers of TorchRL's ``SerialEnv`` / ``ParallelEnv``; being
        state entries, ``reset(td, set_state=True)`` reaches the env through
        transforms and wrappers. ``env.pose`` and ``env.target_position`` give the
        current values.

    Actions:
        ``Categorical(5)``, int64, shape ``batch_size``: 0 turn left 3 deg,
        1 turn right 3 deg, 2/3/4 drive forward 6/12/24 inches (15.24, 30.48,
        60.96 cm). A forward move into a wall stops at the wall. Turns are about
        the centre of the baseline.

    Rewards:
        +1000 when the target's centre ends the action inside the catch zone;
        -1000 when the action leaves the target not wholly inside both images
        (or behind the rig), in which case the robot is put back where it was
        (``lost = True``) and the observation is the pre-action one; 0 otherwise.
        The catch is tested first: the gripper senses the target even where the
        cameras no longer see it whole.

    Starting state:
        Uniform over the arena and headings, among poses where the target is
        wholly inside both images and outside the catch zone. All such poses are
        reachable: turning towards the target keeps it in view, and driving
        straight at a centred target keeps it in view down to the catch zone,
        whose 20-cm depth exceeds the shortest move (the test suite checks with
        the oracle that sampled starts are solvable). A given start is used
        instead with ``env.reset(TensorDict({"start_pose": ...}), set_state=True)``
        (optionally with ``"target_position"``), TorchRL's set-state reset, which
        also works through transforms and batched envs; it must satisfy the same
        conditions (a target inside the arena, finite values). Without
        ``set_state=True`` a ``"start_pose"`` in the input is ignored (TorchRL 0.15's
        rule, adopted early: 0.14 would honour it with a ``FutureWarning``), so
        ``env.reset(env.step_mdp(td).set("_reset", done))`` draws fresh starts.
        The target is at ``config.target_position`` unless ``config.random_target``.
        A config under which valid starts are absent or rare raises a ``ValueError``
        naming the fields to check, at construction: a fixed probe of 64 starts (its
        own stream) must find each within the sampler's 16,384 candidates (about 1 in
        7 is valid in the paper's set-up), so no reset fails in the middle of training. Each candidate takes 3 numbers of the run's stream (a
        random target 2 more), so a run's starts depend on its seed alone.

    Episode end:
        *Terminated* on a catch. *Truncated* after ``config.max_episode_steps``
        steps (lost steps count). Partial resets follow TorchRL's ``"_reset"``
        mask; rows not reset keep their state exactly, and
        ``env.reset(TensorDict({"_reset": mask}, batch))`` returns their current
        observation. (Through a ``TransformedEnv``, TorchRL takes those rows from
        the input tensordict: pass the current one, ``td.set("_reset", mask)``.)

    Raises:
        ValueError: for a ``device`` this machine cannot use, and from
            :meth:`to` for a device other than the env's own.

    Args:
        config: a :class:`StereoNavConfig` (defaults: the paper).

    Keyword Args:
        batch_size: ``()`` (one robot), ``[B]`` or ``[R, B]`` (R runs of B robots).
        device: where all tensors live.
        seed: keys the env's own random stream (no global RNG is ever used): an int,
            or for ``[R, B]`` a sequence of R ints (one stream per run; an int ``s``
            gives the runs ``s, s + 1, ...``). None draws a seed.
        **overrides: :class:`StereoNavConfig` fields to change, e.g. ``from_pixels=True``.

    Examples:
        >>> env = StereoNavEnv(batch_size=[2], seed=0)
        >>> td = env.rollout(3)
        >>> td.batch_size
        torch.Size([2, 3])
        >>> bool((td["next", "pseudo_disparity"] == td["next", "x_left"] - td["next", "x_right"]).all())
        True
        >>> pose = torch.tensor([[1.0, 2.0, 0.0]] * 2, dtype=torch.float64)
        >>> start = env.reset(TensorDict({"start_pose": pose}, [2]), set_state=True)
        >>> start["physical_state"][0].tolist()          # 1 m straight ahead: x_left, d'
        [162, 5]
    """

    _supports_set_state = True

    def _input_td_has_state(self, tensordict: TensorDictBase | None) -> bool:
        # TorchRL 0.15's rule, adopted now: a reset honours ``start_pose`` / ``target_position``
        # only with an explicit ``set_state=True``. (0.14 honours state keys found in the
        # input when ``set_state`` is left unspecified, so the classic
        # ``env.reset(env.step_mdp(td).set("_reset", done))`` would restart a caught
        # robot where it caught the target.) Through TransformedEnv too: it asks its base env.
        return False

    def __init__(
        self,
        config: StereoNavConfig | None = None,
        *,
        batch_size: Sequence[int] | torch.Size | int = (),
        device: torch.device | str | None = None,
        seed: int | Sequence[int] | None = None,
        **overrides,
    ) -> None:
        config = config if config is not None else StereoNavConfig()
        if not isinstance(config, StereoNavConfig):
            raise TypeError(f"config must be a StereoNavConfig, got {type(config).__name__}")
        if overrides:
            config = config.replace(**overrides)
        if isinstance(batch_size, int):
            batch_size = (batch_size,)
        batch_size = torch.Size(batch_size)
        if len(batch_size) > 2 or any(b < 1 for b in batch_size):
            raise ValueError(
                f"batch_size must be (), [B] or [R, B] (R runs of B robots) with sizes >= 1, "
                f"got {tuple(batch_size)}"
            )
        super().__init__(device=checked_device(device), batch_size=batch_size)
        self.config = config
        self.rig = config.rig
        self._num_rows = batch_size.numel()
        self._num_runs = batch_size[0] if len(batch_size) == 2 else 1
        self._robots = self._num_rows // self._num_runs
        self._params = physics.task_params(config)
        self._motion = motion_table(config).numpy()
        self._renderer = (
            StereoRenderer(
                self.rig,
                target_height=config.target_height,
                background=config.background,
                foreground=config.foreground,
                device=self.device,
            )
            if config.from_pixels or config.pixel_block is not None
            else None
        )
        self._on_cpu = self.device.type == "cpu"
        self._keys = np.zeros(self._num_runs, dtype=np.uint64)
        self._counters = np.zeros(self._num_runs, dtype=np.int64)
        self._set_seed(seed)
        # Mutable simulation state, NumPy arrays on the CPU that the kernels step in
        # place (``None`` before the first reset); on a plain object: EnvBase.__setattr__
        # costs ~1 us per assignment on the one-robot hot path. ``pose`` is [N, 5]: the
        # pose and its heading's direction (cos, sin), so forward moves compute no cosine.
        self._sim = SimpleNamespace(pose=None, target=None, start=None, steps=None)
        self._all_rows = np.ones(self._num_rows, dtype=np.bool_)
        self._check_starts_exist()
        self._make_spec()

    _PROBE_ROWS = 64
    _probed: dict[str, int] = {}  # repr(config) -> the probe's status (0: starts are common enough)

    def _check_starts_exist(self) -> None:
        """Refuses, at construction, a config whose valid starts are so rare that a reset in
        the middle of training could fail: a fixed probe of 64 starts (its own stream, so no
        run's draws change) must find each within the sampler's 16,384 candidates. That passes
        where a candidate is valid with probability above about 1 in 2,000 (the paper's
        set-up: 1 in 7), where a reset fails with probability below 1e-3 per 10^6 resets."""
        key = repr(self.config)
        status = self._probed.get(key)
        if status is None:
            n = self._PROBE_ROWS
            pose, start = np.zeros((n, 5)), np.zeros((n, 3))
            target, steps = np.zeros((n, 2)), np.zeros(n, dtype=np.int64)
            status, _ = physics.reset_rows(self._params, stream_keys([0], START_PROBE_STREAM), np.zeros(1, np.int64),
                                           n, np.ones(n, np.bool_), pose, target, start, steps)  # fmt: skip
            self._probed[key] = status = int(status)
        if status:
            raise self._no_start_error(status)

    # ------------------------------------------------------------------ specs
    def _make_spec(self) -> None:
        cfg, shape, device = self.config, self.batch_size, self.device
        width = cfg.image_width
        column = Bounded(0, width - 1, shape=shape, dtype=torch.int64, device=device)
        observation = {
            "x_left": column,
            "x_right": column.clone(),
            "pseudo_disparity": Bounded(
                -(width - 1), width - 1, shape=shape, dtype=torch.int64, device=device
            ),
            "disparity": Unbounded(shape=shape, dtype=torch.float32, device=device),
            "physical_state": Bounded(
                torch.tensor([0, -(width - 1)], device=device).expand(*shape, 2),
                torch.tensor([width - 1, width - 1], device=device).expand(*shape, 2),
                shape=(*shape, 2),
                dtype=torch.int64,
                device=device,
            ),
            "lost": Categorical(2, shape=shape, dtype=torch.bool, device=device),
        }
        pose = Unbounded(shape=(*shape, 3), dtype=torch.float64, device=device)
        if cfg.privileged_observations:
            observation["pose"] = pose
        if cfg.float_observation:
            bounds = observation["physical_state"].space
            observation["observation"] = Bounded(
                scale_physical_state(bounds.low, width), scale_physical_state(bounds.high, width),
                shape=(*shape, 2), dtype=torch.float32, device=device,
            )
        if not cfg.column_features:
            for key in COLUMN_FEATURES:
                del observation[key]
        if cfg.from_pixels:
            image = Bounded(
                0, 255, shape=(*shape, cfg.image_height, width, 3), dtype=torch.uint8, device=device
            )
            observation["pixels_left"] = image
            observation["pixels_right"] = image.clone()
        if cfg.pixel_block is not None:
            rows, cols = cfg.pixel_block
            low, high = sorted((cfg.background / 255, cfg.foreground / 255))
            observation["pixels"] = Bounded(low, high, shape=(*shape, 2, cfg.image_height // rows, width // cols),
                                            dtype=torch.float32, device=device)  # fmt: skip
        # The episode's start pose and target are in both specs, as in TorchRL's
        # Pendulum: as the env's settable state, ``reset(td, set_state=True)`` reaches
        # the env through transforms and batched envs (TransformedEnv forwards only reset
        # and state keys); as outputs of every reset and step, the buffers of
        # SerialEnv / ParallelEnv (which copy back observation, reward and done entries
        # only) carry them. They are ground truth, like a Gym info dict: a learner
        # reads its own in_keys, never these.
        episode = Composite(
            start_pose=pose.clone(),
            target_position=Unbounded(shape=(*shape, 2), dtype=torch.float64, device=device),
            shape=shape,
            device=device,
        )
        observation.update(episode.clone())
        self.observation_spec = Composite(observation, shape=shape, device=device)
        self.state_spec = episode
        self.action_spec = Categorical(cfg.num_actions, shape=shape, dtype=torch.int64, device=device)
        self.reward_spec = Unbounded(shape=(*shape, 1), dtype=torch.float32, device=device)
        flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=device)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=shape, device=device
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | Sequence[int] | None) -> None:
        runs = self._num_runs
        if seed is None:
            seeds = [int(s) for s in np.random.SeedSequence().generate_state(runs, dtype=np.uint64) >> np.uint64(1)]
        elif isinstance(seed, (list, tuple)):
            if len(seed) != runs or not all(is_seed(s) for s in seed):
                raise ValueError(
                    f"seed must be an int in [0, 2**64 - 1] or a sequence of {runs} such ints (one per run), "
                    f"got {seed!r}"
                )
            seeds = [int(s) for s in seed]
        elif not is_seed(seed) or not is_seed(seed + runs - 1):
            raise ValueError(f"seed must be an int in [0, 2**64 - {runs}], a sequence of ints or None, got {seed!r}")
        else:
            seeds = [int(seed) + r for r in range(runs)]
        self._keys[:] = stream_keys(seeds, START_STREAM)
        self._counters[:] = 0
        self.seeds = tuple(seeds)

    def to(self, device) -> StereoNavEnv:
        """Returns ``self`` for its own device; refuses any other.

        The env's specs and output tensors are made for its device at construction;
        build ``StereoNavEnv(..., device=...)`` instead.
        """
        if checked_device(device) != self.device:
            raise ValueError(
                f"StereoNavEnv cannot move from {self.device} to {device!r}: its specs and outputs are built "
                f"for {self.device}; build StereoNavEnv(config, device={str(device)!r}, ...) instead"
            )
        return self

    @property
    def num_runs(self) -> int:
        """R for a ``[R, B]`` env (runs with their own streams), else 1."""
        return self._num_runs

    @property
    def stream_counters(self) -> torch.Tensor:
        """Numbers each run has drawn from its start stream so far (int64 ``[num_runs]``, a copy)."""
        return torch.from_numpy(self._counters.copy())

    # ------------------------------------------------------------------ outputs
    def _tensor(self, array: np.ndarray, *shape: int) -> torch.Tensor:
        """A kernel output as a tensor of ``batch_size + shape`` on the env's device."""
        tensor = torch.from_numpy(array).reshape((*self.batch_size, *shape))
        return tensor if self._on_cpu else tensor.to(self.device)

    def _observation(self, physical, column_values, disparity, edges, lost) -> dict[str, torch.Tensor]:
        """The observation entries of the kernels' arrays."""
        out = {"physical_state": self._tensor(physical, 2), "lost": self._tensor(lost)}
        if self.config.float_observation:
            out["observation"] = scale_physical_state(out["physical_state"], self.config.image_width)
        if self.config.privileged_observations:
            out["pose"] = self._tensor(self._sim.pose[:, :3].copy(), 3)
        if self.config.column_features:
            out["x_left"] = self._tensor(column_values[:, 0].copy())
            out["x_right"] = self._tensor(column_values[:, 1].copy())
            out["pseudo_disparity"] = self._tensor(column_values[:, 2].copy())
            out["disparity"] = self._tensor(disparity)
        if self._renderer is not None:
            edges = torch.from_numpy(edges).to(self.device).reshape(*self.batch_size, 5)
            if self.config.from_pixels:
                out["pixels_left"], out["pixels_right"] = self._renderer(edges[..., :4], edges[..., 4])
            if self.config.pixel_block is not None:
                out["pixels"] = self._renderer.blocks(edges[..., :4], edges[..., 4], self.config.pixel_block)
        return out

    def _episode(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The episodes' ``start_pose`` and ``target_position`` (copies)."""
        return self._tensor(self._sim.start.copy(), 3), self._tensor(self._sim.target.copy(), 2)

    # ------------------------------------------------------------------ step
    def _check_action(self, action: torch.Tensor | None) -> np.ndarray:
        """The validated actions, int64 ``[N]`` on the CPU."""
        if action is None:
            raise KeyError("StereoNavEnv.step needs an 'action' entry")
        n = self.config.num_actions
        if not isinstance(action, torch.Tensor) or action.dtype not in _INTEGER_DTYPES:
            raise TypeError(
                f"action must be an integer tensor of indices in [0, {n - 1}], got "
                f"{getattr(action, 'dtype', type(action).__name__)}"
            )
        if action.shape != self.batch_size:
            raise ValueError(
                f"action must have shape {tuple(self.batch_size)} (the env's batch_size), "
                f"got {tuple(action.shape)}"
            )
        values = as_array(action, np.int64)
        if values.min() < 0 or values.max() >= n:
            raise ValueError(
                f"action values must lie in [0, {n - 1}] ({', '.join(ACTION_NAMES[:n])}), "
                f"got {sorted(set(values.tolist()))}"
            )
        return values

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        sim = self._sim
        if sim.pose is None:
            raise RuntimeError("StereoNavEnv.step called before reset")
        action = self._check_action(tensordict.get("action", None))
        stepping = tensordict.get("_step", None)
        stepping = self._all_rows if stepping is None else as_array(stepping, np.bool_)
        physical, column_values, disparity, edges, reward, lost, terminated, truncated = physics.step_rows(
            self._params, self._motion, sim.pose, sim.target, sim.steps, action, stepping
        )
        out = self._observation(physical, column_values, disparity, edges, lost)
        out["reward"] = self._tensor(reward, 1)
        out["terminated"] = self._tensor(terminated, 1)
        out["truncated"] = self._tensor(truncated, 1)
        out["done"] = self._tensor(terminated | truncated, 1)
        out["start_pose"], out["target_position"] = self._episode()
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ reset
    def _no_start_error(self, status: int) -> ValueError:
        """The error of a config under which (almost) no valid start pose exists."""
        cfg = self.config
        if status == 2:
            reason = (
                "every pose that sees the target wholly is inside the catch zone: check catch_min_distance "
                f"({cfg.catch_min_distance}), catch_max_distance ({cfg.catch_max_distance}) and "
                f"catch_half_width ({cfg.catch_half_width}) against arena_size ({cfg.arena_size})"
            )
        else:
            reason = (
                "the target is never wholly inside both images: check target_width "
                f"({cfg.target_width}), baseline ({cfg.baseline}), hfov_deg ({cfg.hfov_deg}) and "
                f"arena_size ({cfg.arena_size})"
                + (f", target_margin ({cfg.target_margin})" if cfg.random_target else
                   f", target_position ({cfg.target_position})")
            )
        return ValueError(f"no valid start pose in {physics.START_CANDIDATES} random candidates: {reason}")

    def _given_starts(self, tensordict: TensorDictBase | None, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(pose [N, 3], target [N, 2])`` with the requested starts in ``rows`` (bool [N]), validated."""
        pose = None if tensordict is None else tensordict.get("start_pose", None)
        if pose is None:
            keys = [] if tensordict is None else sorted(map(str, tensordict.keys()))
            hint = " ('pose' is the current pose, an observation: a given start is 'start_pose')" if "pose" in keys else ""
            raise ValueError(
                f"reset(..., set_state=True) restarts robots from a given 'start_pose' (float, shape "
                f"{(*self.batch_size, 3)}), optionally with a 'target_position'; the input holds {keys}{hint}"
            )
        if not isinstance(pose, torch.Tensor) or not pose.is_floating_point():
            raise TypeError(f"reset 'start_pose' must be a floating-point tensor, got {pose!r}")
        if pose.shape != (*self.batch_size, 3):
            raise ValueError(
                f"reset 'start_pose' must have shape {(*self.batch_size, 3)}, got {tuple(pose.shape)}"
            )
        pose = pose.detach().to("cpu", torch.float64).reshape(-1, 3).numpy()
        target = tensordict.get("target_position", None)
        index = np.flatnonzero(rows)
        if target is None:
            target = np.empty((self._num_rows, 2), dtype=np.float64)
            # The config's target, or random ones from the runs' streams as for random starts.
            physics.sample_targets(self._params, self._keys, self._counters, self._robots, rows, target)
        else:
            if not isinstance(target, torch.Tensor) or target.shape != (*self.batch_size, 2):
                raise ValueError(
                    f"reset 'target_position' must be a tensor of shape {(*self.batch_size, 2)}, "
                    f"got {getattr(target, 'shape', target)!r}"
                )
            if not target.is_floating_point():
                raise TypeError(f"reset 'target_position' must be a floating-point tensor, got {target.dtype}")
            target = target.detach().to("cpu", torch.float64).reshape(-1, 2).numpy()
            arena = self.config.arena_size
            off = ~((target[index] >= 0) & (target[index] <= arena)).all(-1)  # also NaN
            if off.any():
                raise ValueError(
                    f"reset 'target_position' must lie inside the arena [0, {arena}]^2 (finite); invalid "
                    f"rows: {index[off].tolist()} with targets {target[index][off].tolist()}"
                )
        seen = physics.project_rows(self._params, np.ascontiguousarray(pose[index]),
                                    np.ascontiguousarray(target[index]))  # fmt: skip
        visible, caught = seen[:, 6] > 0, seen[:, 7] > 0
        chosen = pose[index]
        finite = np.isfinite(chosen).all(-1)
        inside = ((chosen[:, :2] >= 0) & (chosen[:, :2] <= self.config.arena_size)).all(-1)
        bad = ~(finite & inside & visible & ~caught)
        if bad.any():
            raise ValueError(
                "reset 'start_pose' must be finite and inside the arena, with the target wholly visible in "
                "both images and outside the catch zone; invalid rows: "
                f"{index[bad].tolist()} with poses {chosen[bad].tolist()}"
            )
        return pose, target

    def _reset(
        self, tensordict: TensorDictBase | None = None, set_state: bool = False, **kwargs
    ) -> TensorDictBase:
        sim = self._sim
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if sim.pose is None:  # the first reset starts every robot
            rows = self._all_rows
            sim.pose = np.zeros((self._num_rows, 5), dtype=np.float64)  # (x, y, heading, cos, sin)
            sim.target = np.zeros((self._num_rows, 2), dtype=np.float64)
            sim.start = np.zeros((self._num_rows, 3), dtype=np.float64)
            sim.steps = np.zeros(self._num_rows, dtype=np.int64)
        elif mask is None:
            rows = self._all_rows
        else:
            rows = as_array(mask, np.bool_, self._num_rows)
        if set_state:
            pose, target = self._given_starts(tensordict, rows)
            sim.pose[rows] = physics.with_direction(np.ascontiguousarray(pose[rows]))
            sim.start[rows], sim.target[rows], sim.steps[rows] = pose[rows], target[rows], 0
        else:
            status, _ = physics.reset_rows(self._params, self._keys, self._counters, self._robots, rows, sim.pose,
                                           sim.target, sim.start, sim.steps)  # fmt: skip
            if status:
                raise self._no_start_error(status)
        out = self.current_observation()
        if mask is not None and tensordict is not None:
            # TorchRL fills the rows not reset from the input tensordict (zeros where it
            # lacks an entry): give it the current observation, so that
            # ``env.reset(TensorDict({"_reset": mask}, batch))`` leaves those rows as they are.
            missing = [key for key in out.keys() if key not in tensordict.keys()]
            if missing:
                tensordict.update(out.select(*missing))
        return out

    def current_observation(self, lost: torch.Tensor | None = None) -> TensorDictBase:
        """What a reset of no row returns: every robot's current observation (with its
        ``lost`` flag, default False), the done entries (False) and the episodes' state.

        A loop that steps the env's arrays by kernels (the fused training loop) rebuilds
        the pending TensorDict with it.
        """
        sim = self._sim
        if sim.pose is None:
            raise RuntimeError("the env has no state before its first reset")
        lost = np.zeros(self._num_rows, dtype=np.bool_) if lost is None else as_array(lost, np.bool_)
        physical, column_values, disparity, edges, _, _ = physics.observe_rows(self._params, sim.pose, sim.target)
        out = self._observation(physical, column_values, disparity, edges, lost.copy())
        flag = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        out.update(done=flag, terminated=flag.clone(), truncated=flag.clone())
        out["start_pose"], out["target_position"] = self._episode()
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    def arrays(self) -> EnvArrays:
        """The simulation's :class:`~torchrl_stereonav.core.arrays.EnvArrays` for the kernels
        of :mod:`torchrl_stereonav.core` (after a reset)."""
        sim = self._sim
        if sim.pose is None:
            raise RuntimeError("the env has no state before its first reset")
        return EnvArrays(self._params, self._motion, sim.pose, sim.target, sim.start, sim.steps, self._keys, self._counters)

    # ------------------------------------------------------------------ state
    def sim_state(self) -> dict[str, torch.Tensor]:
        """Everything that decides the env's future: poses, targets, step counts, streams.

        Tensors only (safe for ``torch.load(weights_only=True)``); restoring it with
        :meth:`load_sim_state` continues bit-for-bit as if never interrupted.
        """
        sim = self._sim
        if sim.pose is None:
            raise RuntimeError("the env has no state before its first reset")
        batch = tuple(self.batch_size)
        return {
            "pose": torch.from_numpy(sim.pose[:, :3].copy()).reshape(*batch, 3),
            "target": torch.from_numpy(sim.target.copy()).reshape(*batch, 2),
            "start": torch.from_numpy(sim.start.copy()).reshape(*batch, 3),
            "steps": torch.from_numpy(sim.steps.copy()).reshape(batch),
            "counters": torch.from_numpy(self._counters.copy()),
        }

    def load_sim_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restores :meth:`sim_state` (same config and batch size).

        Every entry is validated before anything changes: shapes and dtypes, finite
        poses with the robots and targets inside the arena, step counts within the
        step cap, one stream counter per run.
        """
        if not isinstance(state, dict):
            raise ValueError(f"env sim_state must be a dict, got {type(state).__name__}")
        where, cfg, batch = "env sim_state", self.config, tuple(self.batch_size)
        pose = check_tensor(where, "pose", state.get("pose"), dtype=torch.float64, shape=[*batch, 3], finite=True)
        check_tensor(where, "pose[x, y]", pose[..., :2], dtype=torch.float64, low=0, high=cfg.arena_size)
        target = check_tensor(where, "target", state.get("target"), dtype=torch.float64, shape=[*batch, 2],
                              low=0, high=cfg.arena_size)  # fmt: skip
        start = check_tensor(where, "start", state.get("start"), dtype=torch.float64, shape=[*batch, 3],
                             finite=True)  # fmt: skip
        check_tensor(where, "start[x, y]", start[..., :2], dtype=torch.float64, low=0, high=cfg.arena_size)
        steps = check_tensor(where, "steps", state.get("steps"), dtype=torch.int64, shape=list(batch), low=0,
                             high=cfg.max_episode_steps)  # fmt: skip
        counters = check_tensor(where, "counters", state.get("counters"), dtype=torch.int64,
                                shape=[self._num_runs], low=0)  # fmt: skip
        self._sim.pose = physics.with_direction(np.ascontiguousarray(pose.reshape(-1, 3).numpy()))
        self._sim.target = target.reshape(-1, 2).numpy().copy()
        self._sim.start = start.reshape(-1, 3).numpy().copy()
        self._sim.steps = steps.reshape(-1).numpy().copy()
        self._counters[:] = counters.numpy()

    @property
    def pose(self) -> torch.Tensor:
        """Current robot poses ``[*batch_size, 3]`` (privileged; a copy)."""
        if self._sim.pose is None:
            raise RuntimeError("the env has no state before its first reset")
        return self._tensor(self._sim.pose[:, :3].copy(), 3)

    @property
    def target_position(self) -> torch.Tensor:
        """Current target positions ``[*batch_size, 2]`` (privileged; a copy)."""
        if self._sim.target is None:
            raise RuntimeError("the env has no state before its first reset")
        return self._tensor(self._sim.target.copy(), 2)
