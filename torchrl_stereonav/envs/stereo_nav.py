"""The paper's simulated stereo navigation task as a batched TorchRL environment."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_stereonav import geometry
from torchrl_stereonav._checks import check_tensor, checked_device, is_seed
from torchrl_stereonav.envs.render import StereoRenderer

__all__ = ["ACTION_NAMES", "COLUMN_FEATURES", "StereoNavConfig", "StereoNavEnv", "motion_table", "project"]

ACTION_NAMES = ("turn_left", "turn_right", "forward_6in", "forward_12in", "forward_24in")
"""Names of the default actions, by index."""

_INTEGER_DTYPES = (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)
# Start poses are drawn in rounds of this many candidates per row (about 1 in 7 is valid).
_START_CANDIDATES = 16
# Rounds of candidates before the sampler gives up (16,384 candidates a row): the
# paper's set-up almost always needs one round, so only a config without (or with
# almost no) valid start ever gets there.
_START_ROUNDS = 1024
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
        catch_min_distance, catch_max_distance, catch_half_width: the gripper's
            catch zone, a box in the rig frame that the target's centre must be in:
            ``min <= Z <= max`` ahead of the baseline and ``|X| <= half_width``
            sideways. Not in the paper. Defaults: 0.10-0.30 m ahead, +-5 cm, i.e.
            jaws opening to 16 cm around a 6-cm target, reaching 30 cm. The zone is
            deeper (20 cm) than the shortest move (15.24 cm) and closer than
            30 cm needs the target within ~1 degree of the axis; together with the
            visibility rule this leaves no dead ends (see :class:`StereoNavEnv`).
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
        column_features: emit ``x_left``, ``x_right``, ``pseudo_disparity`` and
            ``disparity`` besides ``physical_state`` (default). False leaves
            ``physical_state`` and ``lost``: what the tabular learner reads. TorchRL's ``step`` and ``step_mdp`` pay per entry,
            so this makes a one-robot step cheaper (``benchmarks/learner.py`` measures
            the learning loop both ways). :class:`~torchrl_stereonav.transforms.WidthEquivalence`
            needs the columns.
        privileged_observations: also emit the robot's current ``pose`` as an
            observation, every step (default False). The ground truth is kept out
            of the observation spec by default, so that pipelines which feed every
            observation to a network (``CatTensors`` over ``observation_spec``) do
            not learn from it; the oracle policy and ground-truth plots turn it on.
            The episode's ``start_pose`` and ``target_position`` are always in the
            data, as the env's settable state (see :class:`StereoNavEnv`).
        background, foreground: grey levels (0-255) of the background and target.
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
    column_features: bool = True
    privileged_observations: bool = False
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
        for name in ("from_pixels", "random_target", "column_features", "privileged_observations"):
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


def project(config: StereoNavConfig, x, y, heading, cos, sin, target_x, target_y, *, ops=geometry.TENSOR_OPS):
    """What the robot sees from a pose: ``(state, visible, caught)``.

    ``state`` is ``(x, y, heading, Z, u_lo_left, u_hi_left, u_lo_right, u_hi_right)``
    (floats or tensors, as ``ops``); ``visible``: the target is wholly inside both
    images; ``caught``: it is in the catch zone. The env and the oracle share it.
    """
    rig = config.rig
    lateral, forward = geometry.rig_frame(x, y, cos, sin, target_x, target_y)
    edges = geometry.image_edges(lateral, forward, rig=rig, width=config.target_width, ops=ops)
    visible = geometry.visibility(forward, edges[1], edges[2], image_width=rig.image_width)
    caught = geometry.catch_test(
        lateral,
        forward,
        min_distance=config.catch_min_distance,
        max_distance=config.catch_max_distance,
        half_width=config.catch_half_width,
    )
    return (x, y, heading, forward, *edges), visible, caught


class StereoNavEnv(EnvBase):
    """A robot with a stereo pair must catch a small target (Zhou et al., section 3).

    The robot lives in a 4 x 4 m arena and sees the target (6 cm wide, 15 cm
    tall) with two parallel pinhole cameras 8 cm apart (320 x 240 images). The
    learner's state is the paper's ``(x_left, d')`` (eq. 7): the left-most target
    column in the left image and the pseudo-disparity ``x_left - x_right``
    (eq. 2). All geometry is in :mod:`torchrl_stereonav.geometry`.

    The env is stateful and batched: ``batch_size`` is ``()``, ``[B]`` or
    ``[R, B]`` and every row is an independent robot. With ``[R, B]`` the leading
    dimension holds *runs*: run ``r`` draws its starts (and random targets) from
    its own generator, seeded with ``seed[r]``, so its robots see exactly what a
    ``[B]`` env seeded with ``seed[r]`` sees, whatever the other runs do (the
    learner's runs-as-a-batch design, see :class:`~torchrl_stereonav.training.OnlineTrainer`).
    It runs on any device.

    Observation:
        ========================  =======  ========  =================  ==========================================
        key                       dtype    shape     range              meaning
        ========================  =======  ========  =================  ==========================================
        ``x_left``                int64    ``[]``    ``[0, W-1]``       left-most target column, left image
        ``x_right``               int64    ``[]``    ``[0, W-1]``       right-most target column, right image
        ``pseudo_disparity``      int64    ``[]``    ``[-(W-1), W-1]``  ``x_left - x_right`` (eq. 2)
        ``disparity``             float32  ``[]``    ``> 0``            real disparity ``f b / Z`` of the target
        ``physical_state``        int64    ``[2]``   as above           ``(x_left, pseudo_disparity)``
        ``lost``                  bool     ``[]``                       last action lost the target; undone
        ``pose``                  float64  ``[3]``   arena, ``[-pi,pi)``  robot ``(x, y, heading)``, only with
                                                                        ``privileged_observations``
        ``pixels_left``/``_right``  uint8  ``[H,W,3]``  0-255           images, only with ``from_pixels``
        ========================  =======  ========  =================  ==========================================

        The first four are left out with ``column_features=False``. On the
        catching step the target may be too close to image wholly; the columns
        are then clipped to the image (a terminal observation is never
        bootstrapped from).

    State (``state_spec``; written by every reset, carried unchanged by steps):
        ``start_pose`` (float64 ``[3]``), the pose the episode started from, and
        ``target_position`` (float64 ``[2]``), the episode's target: the
        simulator's ground truth, for given starts, the oracle's plans and
        evaluation, never offered as observations (a learner must not read them).
        ``env.pose`` and ``env.target_position`` give the current values.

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
        A config under which no valid start exists raises a ``ValueError`` naming
        the fields to check after 16,384 candidates (about 1 in 7 is valid in the
        paper's set-up).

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
        seed: seeds the env's own ``torch.Generator`` (the global RNG is never used):
            an int, or for ``[R, B]`` a sequence of R ints (one generator per run; an
            int ``s`` gives the runs ``s, s + 1, ...``). None draws a seed.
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
        seed: int | None = None,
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
        # One robot on the CPU runs the geometry core on Python floats: the same
        # code as for tensors, without ~70 torch dispatches for single numbers.
        self._ops = (
            geometry.FLOAT_OPS
            if self.device.type == "cpu" and self._num_rows == 1
            else geometry.TENSOR_OPS
        )
        table = motion_table(config)
        self._motion_list = [tuple(row) for row in table.tolist()]
        self._turn_table = table[:, 0].to(self.device)
        self._forward_table = table[:, 1].to(self.device)
        self._start_scale = torch.tensor(
            [config.arena_size, config.arena_size, 2 * math.pi], dtype=torch.float64, device=self.device
        )
        self._start_shift = torch.tensor([0.0, 0.0, -math.pi], dtype=torch.float64, device=self.device)
        self._default_target = torch.tensor(
            config.target_position, dtype=torch.float64, device=self.device
        )
        self._renderer = (
            StereoRenderer(
                self.rig,
                target_height=config.target_height,
                background=config.background,
                foreground=config.foreground,
                device=self.device,
            )
            if config.from_pixels
            else None
        )
        self._templates = tuple(
            torch.zeros((), dtype=dtype, device=self.device)
            for dtype in (torch.int64, torch.float64, torch.float32, torch.bool)
        )
        self._num_runs = batch_size[0] if len(batch_size) == 2 else 1
        self._generators = [torch.Generator(device=self.device) for _ in range(self._num_runs)]
        self._set_seed(seed)
        # Mutable simulation state, on a plain object: EnvBase.__setattr__ costs ~1 us
        # per assignment on the one-robot hot path.
        self._sim = SimpleNamespace(state=None, target=None, target_tensor=None, start=None, steps=None)
        self._make_spec()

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
        if not cfg.column_features:
            for key in COLUMN_FEATURES:
                del observation[key]
        if cfg.from_pixels:
            image = Bounded(
                0, 255, shape=(*shape, cfg.image_height, width, 3), dtype=torch.uint8, device=device
            )
            observation["pixels_left"] = image
            observation["pixels_right"] = image.clone()
        self.observation_spec = Composite(observation, shape=shape, device=device)
        # The episode's start pose and target are the env's settable state, so that
        # ``reset(td, set_state=True)`` reaches the env through TorchRL transforms and
        # batched envs (TransformedEnv forwards only reset and state keys). Both are
        # constant within an episode, so TorchRL's step_mdp carrying them from the
        # root is exact; the current pose is an observation, and only on request.
        self.state_spec = Composite(
            start_pose=pose.clone(),
            target_position=Unbounded(shape=(*shape, 2), dtype=torch.float64, device=device),
            shape=shape,
            device=device,
        )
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
            seeds = [int(g.seed()) for g in self._generators]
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
        for generator, value in zip(self._generators, seeds):
            generator.manual_seed(value)
        self.seeds = tuple(seeds)

    def to(self, device) -> StereoNavEnv:
        """Returns ``self`` for its own device; refuses any other.

        The env's generators, tables and simulation state are made on its device at
        construction (a ``torch.Generator`` cannot change device); build
        ``StereoNavEnv(..., device=...)`` instead.
        """
        if checked_device(device) != self.device:
            raise ValueError(
                f"StereoNavEnv cannot move from {self.device} to {device!r}: its generators and state live "
                f"on {self.device}; build StereoNavEnv(config, device={str(device)!r}, ...) instead"
            )
        return self

    @property
    def num_runs(self) -> int:
        """R for a ``[R, B]`` env (runs with their own generators), else 1."""
        return self._num_runs

    @property
    def generator(self) -> torch.Generator:
        """The env's random generator (start poses and random targets); the first run's."""
        return self._generators[0]

    @property
    def generators(self) -> tuple[torch.Generator, ...]:
        """One generator per run (``num_runs`` of them)."""
        return tuple(self._generators)

    # ------------------------------------------------------------------ physics
    # The state is a tuple of components, Python floats for one CPU robot and
    # [*batch_size] tensors otherwise:
    #   (x, y, heading, Z, u_lo_left, u_hi_left, u_lo_right, u_hi_right)
    # i.e. the pose and what the observation needs. The target, fixed within an
    # episode, is kept apart (self._sim.target and its stacked self._sim.target_tensor).
    def _project(self, x, y, heading, cos, sin, target_x, target_y, ops):
        """The state of a pose, with its ``(visible, caught)`` flags."""
        return project(self.config, x, y, heading, cos, sin, target_x, target_y, ops=ops)

    def _state_of(self, pose: torch.Tensor, target: torch.Tensor):
        """Tensor state and flags for ``[..., 3]`` poses and ``[..., 2]`` targets."""
        heading = pose[..., 2]
        cos, sin = geometry.heading_direction(heading)
        return self._project(pose[..., 0], pose[..., 1], heading, cos, sin,
                             target[..., 0], target[..., 1], geometry.TENSOR_OPS)  # fmt: skip

    def _observation(self, state, lost, done_flags=None) -> dict[str, torch.Tensor]:
        """Observation entries (and, given ``(reward, terminated, truncated)``, the step's
        reward and done entries) of a state."""
        ops, rig = self._ops, self.rig
        x, y, heading, forward, *edges = state
        x_left, x_right = geometry.columns(edges[0], edges[3], image_width=rig.image_width, ops=ops)
        pseudo_disparity = x_left - x_right
        disparity = rig.focal * rig.baseline / forward
        if ops is geometry.FLOAT_OPS:
            obs = self._float_outputs(
                x_left, x_right, pseudo_disparity, disparity, lost, (x, y, heading), done_flags
            )
            if self._renderer is not None:
                edges = torch.tensor(edges, dtype=torch.float64, device=self.device)
                forward = torch.tensor(forward, dtype=torch.float64, device=self.device)
                edges, forward = edges.reshape(*self.batch_size, 4), forward.reshape(self.batch_size)
        else:
            edges = torch.stack(edges, dim=-1)
            obs = {
                "physical_state": torch.stack((x_left, pseudo_disparity), dim=-1),
                "lost": lost,
            }
            if self.config.privileged_observations:
                obs["pose"] = torch.stack((x, y, heading), dim=-1)
            if self.config.column_features:
                obs.update(x_left=x_left, x_right=x_right, pseudo_disparity=pseudo_disparity,
                           disparity=disparity.float())  # fmt: skip
            if done_flags is not None:
                reward, terminated, truncated = done_flags
                obs["reward"] = reward.to(torch.float32).unsqueeze(-1)
                obs["terminated"] = terminated.unsqueeze(-1)
                obs["truncated"] = truncated.unsqueeze(-1)
                obs["done"] = obs["terminated"] | obs["truncated"]
        if self._renderer is not None:
            obs["pixels_left"], obs["pixels_right"] = self._renderer(edges, forward)
        return obs

    def _float_outputs(self, x_left, x_right, pseudo_disparity, disparity, lost, pose, done_flags):
        # ``new_full`` on a template tensor is the cheapest way to make a small tensor
        # (about 4x faster than ``torch.tensor``); this path is dominated by such calls.
        ints, floats, singles, flags = self._templates
        shape = self.batch_size
        # One robot: shape (), [1] or [1, 1]; nest the values once per batch dimension.
        wrap = ((lambda v: v), (lambda v: [v]), (lambda v: [[v]]))[len(shape)]
        out = {
            "physical_state": ints.new_tensor(wrap((x_left, pseudo_disparity))),
            "lost": flags.new_full(shape, lost),
        }
        if self.config.privileged_observations:
            out["pose"] = floats.new_tensor(wrap(pose))
        if self.config.column_features:
            out["x_left"] = ints.new_full(shape, x_left)
            out["x_right"] = ints.new_full(shape, x_right)
            out["pseudo_disparity"] = ints.new_full(shape, pseudo_disparity)
            out["disparity"] = singles.new_full(shape, disparity)
        if done_flags is not None:
            reward, terminated, truncated = done_flags
            shape = (*shape, 1)
            out["reward"] = singles.new_full(shape, reward)
            out["terminated"] = flags.new_full(shape, terminated)
            out["truncated"] = flags.new_full(shape, truncated)
            out["done"] = flags.new_full(shape, terminated or truncated)
        return out

    # ------------------------------------------------------------------ step
    def _check_action(self, action: torch.Tensor | None):
        """The validated action: an int (one CPU robot) or an int64 tensor."""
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
        if self._ops is geometry.FLOAT_OPS:
            value = int(action)
            low = high = value
        else:
            low, high = (int(v) for v in torch.aminmax(action))
        if low < 0 or high >= n:
            raise ValueError(
                f"action values must lie in [0, {n - 1}] ({', '.join(ACTION_NAMES[:n])}), "
                f"got {sorted(set(action.flatten().tolist()))}"
            )
        if self._ops is geometry.FLOAT_OPS:
            return value
        return action.to(device=self.device, dtype=torch.int64)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._sim.state is None:
            raise RuntimeError("StereoNavEnv.step called before reset")
        cfg, ops, old = self.config, self._ops, self._sim.state
        action = self._check_action(tensordict.get("action", None))
        if ops is geometry.FLOAT_OPS:
            turn, distance = self._motion_list[action]
        else:
            turn = self._turn_table.index_select(0, action.reshape(-1)).reshape(action.shape)
            distance = self._forward_table.index_select(0, action.reshape(-1)).reshape(action.shape)
        x, y, heading, cos, sin = geometry.advance_pose(
            old[0], old[1], old[2], turn, distance, arena_size=cfg.arena_size, ops=ops
        )
        new, visible, caught = self._project(x, y, heading, cos, sin, *self._sim.target, ops)
        lost = ops.logical_not(caught | visible)
        stepping = tensordict.get("_step", None)
        if stepping is None:
            keep, steps = lost, self._sim.steps + 1
        else:  # TorchRL partial steps: the other rows stand still.
            stepping = stepping.reshape(self.batch_size).to(self.device)
            if ops is geometry.FLOAT_OPS:
                stepping = bool(stepping)
            caught, lost = caught & stepping, lost & stepping
            keep, steps = lost | ops.logical_not(stepping), self._sim.steps + stepping
        if ops is geometry.FLOAT_OPS:
            state = old if keep else new
        else:
            state = tuple(ops.where(keep, o, n) for o, n in zip(old, new))
        self._sim.state, self._sim.steps = state, steps
        truncated = (steps >= cfg.max_episode_steps) & ops.logical_not(caught)
        if ops is geometry.FLOAT_OPS:
            reward = cfg.catch_reward if caught else (cfg.lost_reward if lost else 0.0)
        else:
            reward = torch.where(caught, cfg.catch_reward, torch.where(lost, cfg.lost_reward, 0.0))
        out = self._observation(state, lost, (reward, caught, truncated))
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ reset
    def _sample_targets(self, n: int, generator: torch.Generator) -> torch.Tensor:
        cfg = self.config
        if not cfg.random_target:
            return self._default_target.expand(n, 2)
        span = cfg.arena_size - 2 * cfg.target_margin
        draw = torch.rand(n, 2, generator=generator, device=self.device, dtype=torch.float64)
        return cfg.target_margin + span * draw

    def _sample_starts(self, target: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Rejection-samples one valid start per row of ``target`` ``[n, 2]``: its pose
        ``[n, 3]`` and its state components ``[8, n]`` (as ``_state_of`` gives them)."""
        n, device = target.shape[0], self.device
        pose = torch.empty(n, 3, dtype=torch.float64, device=device)
        states = torch.empty(8, n, dtype=torch.float64, device=device)
        scale, shift = self._start_scale, self._start_shift
        pending = torch.arange(n, device=device)
        seen = False  # any candidate with the target wholly visible (for the error only)
        for _ in range(_START_ROUNDS):
            if not pending.numel():
                break
            k = pending.numel()
            draw = torch.rand(
                k, _START_CANDIDATES, 3, generator=generator, device=device,
                dtype=torch.float64,
            )  # fmt: skip
            candidates = draw * scale + shift
            state, visible, caught = self._state_of(candidates, target[pending].unsqueeze(1))
            valid = visible & ~caught
            found = valid.any(dim=1)
            if not seen and not bool(found.any()):
                seen = bool(visible.any())
            first = valid.to(torch.int8).argmax(dim=1)
            pick = (torch.arange(k, device=device), first)
            chosen, chosen_state = candidates[pick], torch.stack(state)[:, pick[0], pick[1]]
            if bool(found.all()):  # the common case (about 9 rounds in 10): no masks needed
                pose[pending], states[:, pending] = chosen, chosen_state
                break
            pose[pending[found]] = chosen[found]
            states[:, pending[found]] = chosen_state[:, found]
            pending = pending[~found]
        else:
            if pending.numel():
                raise self._no_start_error(seen or bool(found.any()))
        return pose, states

    def _no_start_error(self, seen: bool) -> ValueError:
        """The error of a config under which (almost) no valid start pose exists."""
        cfg, tried = self.config, _START_ROUNDS * _START_CANDIDATES
        if seen:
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
        return ValueError(f"no valid start pose in {tried} random candidates: {reason}")

    def _given_starts(self, tensordict: TensorDictBase, rows: torch.Tensor):
        """``(pose [n, 3], target [n, 2])`` requested for ``rows``, validated."""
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
        pose = pose.to(self.device, torch.float64).reshape(-1, 3)[rows]
        target = tensordict.get("target_position", None)
        if target is None:
            target = self._random_targets(rows)
        else:
            if not isinstance(target, torch.Tensor) or target.shape != (*self.batch_size, 2):
                raise ValueError(
                    f"reset 'target_position' must be a tensor of shape {(*self.batch_size, 2)}, "
                    f"got {getattr(target, 'shape', target)!r}"
                )
            if not target.is_floating_point():
                raise TypeError(f"reset 'target_position' must be a floating-point tensor, got {target.dtype}")
            target = target.to(self.device, torch.float64).reshape(-1, 2)[rows]
            arena = self.config.arena_size
            off = ~((target >= 0) & (target <= arena)).all(-1)  # also NaN
            if bool(off.any()):
                raise ValueError(
                    f"reset 'target_position' must lie inside the arena [0, {arena}]^2 (finite); invalid "
                    f"rows: {rows[off].tolist()} with targets {target[off].tolist()}"
                )
        _, visible, caught = self._state_of(pose, target)
        finite = torch.isfinite(pose).all(-1)
        inside = ((pose[:, :2] >= 0) & (pose[:, :2] <= self.config.arena_size)).all(-1)
        bad = ~(finite & inside & visible & ~caught)
        if bool(bad.any()):
            raise ValueError(
                "reset 'start_pose' must be finite and inside the arena, with the target wholly visible in "
                "both images and outside the catch zone; invalid rows: "
                f"{rows[bad].tolist()} with poses {pose[bad].tolist()}"
            )
        return pose, target

    def _reset(
        self, tensordict: TensorDictBase | None = None, set_state: bool = False, **kwargs
    ) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or self._sim.state is None:  # the first reset starts every robot
            rows = torch.arange(self._num_rows, device=self.device)
        else:
            rows = mask.reshape(self._num_rows).to(self.device).nonzero().squeeze(-1)
        given = self._given_starts(tensordict, rows) if set_state else None
        if given is None and self._ops is geometry.FLOAT_OPS:
            return self._reset_one()
        if given is None:
            pose, target, state = self._random_starts(rows)
        else:
            pose, target = given
            state = torch.stack(self._state_of(pose, target)[0])
        if rows.numel():  # ``state``: [8, n] components of the restarted rows
            if self._sim.target_tensor is None or rows.numel() == self._num_rows:
                all_target, all_start = target, pose
                steps = torch.zeros(self._num_rows, dtype=torch.int64, device=self.device)
                state = state.unbind(0)
            else:  # rows not reset keep their state exactly
                stacked = torch.stack(self._sim.state).reshape(8, -1)
                stacked[:, rows] = state
                state = stacked.unbind(0)
                all_target = self._sim.target_tensor.reshape(-1, 2).index_copy(0, rows, target)
                all_start = self._sim.start.reshape(-1, 3).index_copy(0, rows, pose)
                steps = self._steps_tensor().index_fill(0, rows, 0)
            self._sim.target_tensor = all_target.reshape(*self.batch_size, 2)
            self._sim.start = all_start.reshape(*self.batch_size, 3)
            if self._ops is geometry.FLOAT_OPS:
                self._sim.state = tuple(c.item() for c in state)
                self._sim.target = tuple(all_target.flatten().tolist())
                self._sim.steps = int(steps)
            else:
                self._sim.state = tuple(c.reshape(self.batch_size) for c in state)
                self._sim.target = (self._sim.target_tensor[..., 0], self._sim.target_tensor[..., 1])
                self._sim.steps = steps.reshape(self.batch_size)
        lost = False if self._ops is geometry.FLOAT_OPS else torch.zeros(
            self.batch_size, dtype=torch.bool, device=self.device
        )
        out = self._reset_output(self._observation(self._sim.state, lost))
        if mask is not None and tensordict is not None:
            # TorchRL fills the rows not reset from the input tensordict (zeros where it
            # lacks an entry): give it the current observation, so that
            # ``env.reset(TensorDict({"_reset": mask}, batch))`` leaves those rows as they are.
            missing = [key for key in out.keys() if key not in tensordict.keys()]
            if missing:
                tensordict.update(out.select(*missing))
        return out

    def _run_groups(self, rows: torch.Tensor):
        """``(slice, generator)`` for the entries of ``rows`` (flat, increasing row
        indices) that belong to each run, in run order."""
        if self._num_runs == 1:
            yield slice(None), self._generators[0]
            return
        runs = (rows // self.batch_size[1]).tolist()
        start = 0
        while start < len(runs):
            end = start
            while end < len(runs) and runs[end] == runs[start]:
                end += 1
            yield slice(start, end), self._generators[runs[start]]
            start = end

    def _random_targets(self, rows: torch.Tensor) -> torch.Tensor:
        """Targets ``[n, 2]`` for ``rows``, each run's from its own generator."""
        target = torch.empty(rows.numel(), 2, dtype=torch.float64, device=self.device)
        for part, generator in self._run_groups(rows):
            target[part] = self._sample_targets(target[part].shape[0], generator)
        return target

    def _random_starts(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(pose [n, 3], target [n, 2], state [8, n])`` for ``rows``: each run draws its
        rows' targets, then their poses, from its own generator."""
        if self._num_runs == 1:
            target = self._sample_targets(rows.numel(), self._generators[0])
            pose, state = self._sample_starts(target, self._generators[0])
            return pose, target, state
        pose = torch.empty(rows.numel(), 3, dtype=torch.float64, device=self.device)
        target = torch.empty(rows.numel(), 2, dtype=torch.float64, device=self.device)
        state = torch.empty(8, rows.numel(), dtype=torch.float64, device=self.device)
        one_row = self.device.type == "cpu"  # a run restarting one CPU robot: floats
        for part, generator in self._run_groups(rows):
            target[part] = self._sample_targets(part.stop - part.start, generator)
            if one_row and part.stop - part.start == 1:
                start = self._float_start(generator, *target[part][0].tolist())
                state[:, part.start] = self._templates[1].new_tensor(start)
                pose[part] = state[:3, part].T
            else:
                pose[part], state[:, part] = self._sample_starts(target[part], generator)
        return pose, target, state

    def _float_start(self, generator: torch.Generator, target_x: float, target_y: float) -> tuple[float, ...]:
        """One random start on Python floats: its 8 state components.

        The same draws and the same choice (the first valid candidate of each
        block) as :meth:`_sample_starts` for one row, without ~50 tensor ops.
        """
        cfg = self.config
        ops, arena, turn, shift = geometry.FLOAT_OPS, cfg.arena_size, 2 * math.pi, -math.pi
        seen = False
        for _ in range(_START_ROUNDS):
            draw = torch.rand(1, _START_CANDIDATES, 3, generator=generator, device=self.device,
                              dtype=torch.float64).tolist()[0]  # fmt: skip
            headings = [c * turn + shift for _, _, c in draw]
            # heading_direction for all candidates in one torch call (the same values as
            # FLOAT_OPS' per-number torch cosine, without 32 dispatches).
            cos_sin = geometry.heading_direction(torch.tensor(headings, dtype=torch.float64))
            for (a, b, _), heading, cos, sin in zip(draw, headings, *(v.tolist() for v in cos_sin)):
                x, y = a * arena + 0.0, b * arena + 0.0
                candidate, visible, caught = self._project(x, y, heading, cos, sin, target_x, target_y, ops)
                if visible and not caught:
                    return candidate
                seen = seen or visible
        raise self._no_start_error(seen)

    def _reset_one(self) -> TensorDictBase:
        """A random start for one CPU robot on Python floats (:meth:`_float_start`)."""
        generator = self._generators[0]
        target = self._sample_targets(1, generator)
        target_x, target_y = target[0].tolist()
        state = self._float_start(generator, target_x, target_y)
        self._sim.state, self._sim.steps = state, 0
        self._sim.target, self._sim.target_tensor = (target_x, target_y), target.reshape(*self.batch_size, 2)
        self._sim.start = self._templates[1].new_tensor(state[:3]).reshape(*self.batch_size, 3)
        return self._reset_output(self._observation(state, False, None))

    def _reset_output(self, out: dict[str, torch.Tensor]) -> TensorDictBase:
        """A reset's observation entries with the (all False) done entries and the
        episodes' state (``start_pose``, ``target_position``)."""
        flag = self._templates[3].new_zeros((*self.batch_size, 1))
        out.update(done=flag, terminated=flag.clone(), truncated=flag.clone(),
                   start_pose=self._sim.start.clone(), target_position=self._sim.target_tensor.clone())  # fmt: skip
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    def _steps_tensor(self) -> torch.Tensor:
        return torch.as_tensor(self._sim.steps, device=self.device).reshape(self._num_rows)

    # ------------------------------------------------------------------ extras
    def _components(self, indices: tuple[int, ...]) -> torch.Tensor:
        if self._sim.state is None:
            raise RuntimeError("the env has no state before its first reset")
        values = [self._sim.state[i] for i in indices]
        if self._ops is geometry.FLOAT_OPS:
            return torch.tensor(values, dtype=torch.float64).reshape(*self.batch_size, len(values))
        return torch.stack(values, dim=-1)

    def sim_state(self) -> dict[str, torch.Tensor]:
        """Everything that decides the env's future: state, target, step counts, RNG.

        Tensors only (safe for ``torch.load(weights_only=True)``); restoring it with
        :meth:`load_sim_state` continues bit-for-bit as if never interrupted.
        """
        if self._sim.state is None:
            raise RuntimeError("the env has no state before its first reset")
        components = [torch.as_tensor(c, dtype=torch.float64, device=self.device) for c in self._sim.state]
        return {
            "state": torch.stack(components).reshape(len(components), *self.batch_size).cpu(),
            "target": self._sim.target_tensor.cpu().clone(),
            "start": self._sim.start.cpu().clone(),
            "steps": torch.as_tensor(self._sim.steps, dtype=torch.int64).reshape(self.batch_size).cpu(),
            "generators": torch.stack([g.get_state() for g in self._generators]),
        }

    def load_sim_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restores :meth:`sim_state` (same config, batch size and device).

        Every entry is validated before anything changes: shapes and dtypes, finite
        states with the robots and targets inside the arena, step counts within the
        step cap, one generator state per run.
        """
        if not isinstance(state, dict):
            raise ValueError(f"env sim_state must be a dict, got {type(state).__name__}")
        where, cfg, batch = "env sim_state", self.config, tuple(self.batch_size)
        components = check_tensor(where, "state", state.get("state"), dtype=torch.float64, shape=[8, *batch],
                                  finite=True)  # fmt: skip
        target = check_tensor(where, "target", state.get("target"), dtype=torch.float64, shape=[*batch, 2],
                              low=0, high=cfg.arena_size)  # fmt: skip
        check_tensor(where, "state[x, y]", components[:2], dtype=torch.float64, low=0, high=cfg.arena_size)
        start = check_tensor(where, "start", state.get("start"), dtype=torch.float64, shape=[*batch, 3],
                             finite=True)  # fmt: skip
        check_tensor(where, "start[x, y]", start[..., :2], dtype=torch.float64, low=0, high=cfg.arena_size)
        steps = check_tensor(where, "steps", state.get("steps"), dtype=torch.int64, shape=list(batch), low=0,
                             high=cfg.max_episode_steps)  # fmt: skip
        generators = check_tensor(where, "generators", state.get("generators"), dtype=torch.uint8,
                                  shape=[self._num_runs, None])  # fmt: skip
        expected = self._generators[0].get_state().numel()
        if generators.shape[1] != expected:
            raise ValueError(f"corrupted or mismatched checkpoint: {where} 'generators' must hold {expected} "
                             f"bytes per run (a {self.device.type} generator), got {generators.shape[1]}")  # fmt: skip
        components = components.to(self.device)
        target = target.to(self.device)
        self._sim.target_tensor = target.clone()
        self._sim.start = start.to(self.device).clone()
        if self._ops is geometry.FLOAT_OPS:
            self._sim.state = tuple(float(c) for c in components.reshape(8))
            self._sim.target = tuple(target.flatten().tolist())
            self._sim.steps = int(steps)
        else:
            self._sim.state = tuple(components.unbind(0))
            self._sim.target = (self._sim.target_tensor[..., 0], self._sim.target_tensor[..., 1])
            self._sim.steps = steps.to(self.device).clone()
        for generator, value in zip(self._generators, generators):
            generator.set_state(value.clone())

    @property
    def pose(self) -> torch.Tensor:
        """Current robot poses ``[*batch_size, 3]`` (privileged; a copy)."""
        return self._components((0, 1, 2))

    @property
    def target_position(self) -> torch.Tensor:
        """Current target positions ``[*batch_size, 2]`` (privileged)."""
        if self._sim.target_tensor is None:
            raise RuntimeError("the env has no state before its first reset")
        return self._sim.target_tensor
