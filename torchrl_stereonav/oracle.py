"""A privileged shortest-path planner over the simulator's deterministic dynamics.

The oracle is the yardstick of every learning result ("test steps / oracle
steps"). It reads the true pose and target position (never available to a
learner) and runs a breadth-first search over the poses the five actions reach,
batched over many starts at once, with the very motion and projection kernels the
env uses (:mod:`torchrl_stereonav.core.physics`). The search runs on the CPU.

An action that loses sight of the target is undone by the env at the cost of a
step, so it is never part of a shortest plan; the search drops it. Poses are
merged when they agree on the turn count since the start and on the position to
1 micrometre, which only ever merges poses the dynamics cannot tell apart.

Plans are memoized: the last :data:`_CACHE_SIZE` calls' results are kept by task,
depth and the exact bits of the starts, so the same test starts (every run of an
experiment, every cell of a sweep, tests against the oracle) are searched once per
process. Each call gets its own copy of the result.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


from torchrl_stereonav.core import physics
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig, motion_table

__all__ = ["OraclePlan", "OraclePolicy", "plan"]

_POSITION_QUANTUM = 1e-6  # metres: poses closer than this are merged
_MAX_STARTS_PER_SEARCH = 2048  # starts searched together (bounded by the merge keys' range too)
_CACHE_SIZE = 64  # plans kept (a few KB each for a hundred starts)
# Expanded rows one breadth-first layer may hold (about 100 bytes each): a search whose layer
# would exceed it is split into halves of its starts, and a single start beyond it (tiny
# moves and turns make millions of distinct poses) reports -1, as a start deeper than
# max_steps does. In the paper's task one start's layers peak at 141k rows (the worst of 200
# test starts), and 2,048 starts together at 6.7M.
_MAX_LAYER_ROWS = 2**20
_CACHE: OrderedDict[tuple, tuple[torch.Tensor, torch.Tensor]] = OrderedDict()


@dataclass(frozen=True)
class OraclePlan:
    """Result of :func:`plan` for ``N`` starts.

    Attributes:
        steps: ``[N]`` int64, fewest actions that catch the target; ``-1`` where
            no plan of at most ``max_steps`` actions exists, or where one start's search
            outgrows the oracle's memory budget (about 1M poses a layer: tiny moves and
            turns in a large arena).
        first_action: ``[N]`` int64, the smallest first action among the
            shortest plans; ``-1`` where ``steps`` is ``-1`` or ``0``.
    """

    steps: torch.Tensor
    first_action: torch.Tensor


@torch.no_grad()
def plan(
    config: StereoNavConfig,
    pose: torch.Tensor,
    target_position: torch.Tensor | None = None,
    *,
    max_steps: int = 40,
) -> OraclePlan:
    """Fewest steps to catch the target from each pose (breadth-first search).

    Args:
        config: the task (arena, rig, actions, catch zone).
        pose: ``[N, 3]`` start poses ``(x, y, heading)`` (a ``[3]`` pose counts as ``N = 1``).
        target_position: ``[N, 2]`` or ``[2]`` target centres; defaults to
            ``config.target_position``.
        max_steps: search depth; starts needing more report ``-1``.

    Returns:
        An :class:`OraclePlan`.

    Examples:
        >>> cfg = StereoNavConfig()
        >>> # 1 m in front of the target, facing it: two 12-inch moves end 0.39 m
        >>> # away, outside the zone; 24 + 6 inches end 0.24 m away, inside it.
        >>> plan(cfg, torch.tensor([1.0, 2.0, 0.0])).steps.tolist()
        [2]
    """
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 0:
        raise ValueError(f"max_steps must be an int >= 0, got {max_steps!r}")
    if not isinstance(pose, torch.Tensor) or not pose.is_floating_point() or pose.shape[-1] != 3:
        raise ValueError(f"pose must be a float tensor of shape [N, 3] or [3], got {pose!r}")
    pose = pose.reshape(-1, 3).to(torch.float64)
    device = pose.device
    if target_position is None:
        target_position = torch.tensor(config.target_position, dtype=torch.float64)
    if not isinstance(target_position, torch.Tensor) or target_position.shape[-1] != 2:
        raise ValueError(f"target_position must be a tensor of shape [N, 2] or [2], got {target_position!r}")
    target_position = target_position.to(device, torch.float64).reshape(-1, 2)
    target_position = target_position.expand(pose.shape[0], 2)
    arena = config.arena_size
    for name, value in (("pose", pose[:, :2]), ("target_position", target_position)):
        outside = ~((value >= 0) & (value <= arena)).all(-1)  # also NaN
        if bool(outside.any()):
            raise ValueError(f"{name} must lie inside the arena [0, {arena}]^2; rows {outside.nonzero().flatten().tolist()}")
    if not bool(torch.isfinite(pose[:, 2]).all()):
        raise ValueError("pose headings must be finite")
    # A merge key packs (start, net turns, x, y) into one int64: as many starts per search
    # as fit (2048 for the paper's 4-m arena at the default depth).
    cells = _position_cells(arena)
    per_search = min(_MAX_STARTS_PER_SEARCH, (2**63 - 1) // ((2 * max_steps + 1) * cells * cells))
    if per_search < 1:
        raise ValueError(f"max_steps={max_steps} in a {arena}-m arena is too deep for the oracle's merge keys")
    key = (repr(config), max_steps, pose.shape[0], pose.cpu().numpy().tobytes(),
           target_position.cpu().contiguous().numpy().tobytes())  # fmt: skip
    found = _CACHE.get(key)
    if found is None:
        results = [
            result
            for i in range(0, pose.shape[0], per_search)
            for result in _search_within_budget(config, pose[i : i + per_search], target_position[i : i + per_search],
                                                max_steps)  # fmt: skip
        ]
        found = _CACHE[key] = (torch.cat([r[0].cpu() for r in results]), torch.cat([r[1].cpu() for r in results]))
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return OraclePlan(steps=found[0].to(device, copy=True), first_action=found[1].to(device, copy=True))


def _position_cells(arena_size: float) -> int:
    """Quantised positions per axis: ``[0, arena_size]`` in steps of ``_POSITION_QUANTUM``."""
    return int(math.ceil(arena_size / _POSITION_QUANTUM)) + 1


def _merge_keys(owner, turns, x, y, turn_span: int, cells: int) -> torch.Tensor:
    """One int64 per (start, net turns, quantised x, y); distinct for distinct tuples (the
    caller bounds the starts so that the largest key fits)."""
    qx = torch.round(x / _POSITION_QUANTUM).long()
    qy = torch.round(y / _POSITION_QUANTUM).long()
    return ((owner * turn_span + turns) * cells + qx) * cells + qy


def _search_within_budget(config, pose, target, max_steps) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``_search`` of the starts, in halves where a layer of them together would exceed the
    row budget (the starts are independent, so the split changes no result)."""
    found = _search(config, pose, target, max_steps, split_if_over=pose.shape[0] > 1)
    if found is not None:
        return [found]
    half = pose.shape[0] // 2
    return (_search_within_budget(config, pose[:half], target[:half], max_steps)
            + _search_within_budget(config, pose[half:], target[half:], max_steps))  # fmt: skip


def _search(config, pose, target, max_steps, split_if_over: bool = False):
    out_device, device = pose.device, torch.device("cpu")
    pose, target = pose.cpu().contiguous(), target.cpu().contiguous()
    n = pose.shape[0]
    params, motion = physics.task_params(config), motion_table(config).numpy()
    num_actions = motion.shape[0]
    steps = torch.full((n,), -1, dtype=torch.int64, device=device)
    first_action = torch.full((n,), -1, dtype=torch.int64, device=device)
    x, y, heading = pose[:, 0], pose[:, 1], pose[:, 2]
    caught = torch.from_numpy(physics.project_rows(params, pose.numpy(), target.numpy())[:, 7] > 0)
    steps[caught] = 0
    owner = torch.arange(n, device=device)
    live = ~caught
    owner, x, y, heading = owner[live], x[live], y[live], heading[live]
    turns = torch.zeros_like(owner)
    first = torch.full_like(owner, -1)
    turn_span = 2 * max_steps + 1
    visited = torch.empty(0, dtype=torch.int64, device=device)
    actions = torch.arange(num_actions, device=device)
    turn_delta = torch.zeros(num_actions, dtype=torch.int64, device=device)
    turn_delta[0], turn_delta[1] = 1, -1
    for depth in range(1, max_steps + 1):
        if owner.numel() == 0:
            break
        m = owner.numel()
        if m * num_actions > _MAX_LAYER_ROWS:
            if split_if_over:
                return None
            break  # one start beyond the budget: unsolved starts stay -1
        act = actions.repeat(m)
        rep = lambda v: v.repeat_interleave(num_actions)  # noqa: E731
        owner_e, first_e = rep(owner), rep(first)
        first_e = torch.where(first_e < 0, act, first_e)
        moved, visible, caught = physics.transition_rows(
            params, motion, torch.stack((rep(x), rep(y), rep(heading)), -1).numpy(), act.numpy(),
            target[owner_e].numpy(),
        )  # fmt: skip
        moved, visible, caught = torch.from_numpy(moved), torch.from_numpy(visible), torch.from_numpy(caught)
        nx, ny, nh = moved[:, 0], moved[:, 1], moved[:, 2]
        if bool(caught.any()):
            best = torch.full((n,), num_actions, dtype=torch.int64, device=device)
            best.scatter_reduce_(0, owner_e[caught], first_e[caught], reduce="amin")
            solved = best < num_actions
            steps[solved] = depth
            first_action[solved] = best[solved]
        unsolved = steps[owner_e] < 0
        keep = visible & ~caught & unsolved
        owner_e, first_e, act = owner_e[keep], first_e[keep], act[keep]
        nx, ny, nh = nx[keep], ny[keep], nh[keep]
        turns_e = rep(turns)[keep] + turn_delta[act]
        keys = _merge_keys(owner_e, turns_e + max_steps, nx, ny, turn_span, _position_cells(config.arena_size))
        unique, inverse = torch.unique(keys, return_inverse=True)
        # One node per merged pose, carrying the smallest first action that reaches it.
        best_first = torch.full((unique.numel(),), num_actions, dtype=torch.int64, device=device)
        best_first.scatter_reduce_(0, inverse, first_e, reduce="amin")
        representative = torch.full((unique.numel(),), keys.numel(), dtype=torch.int64, device=device)
        representative.scatter_reduce_(
            0, inverse, torch.arange(keys.numel(), device=device), reduce="amin"
        )
        fresh = ~torch.isin(unique, visited)
        pick = representative[fresh]
        owner, x, y, heading = owner_e[pick], nx[pick], ny[pick], nh[pick]
        turns, first = turns_e[pick], best_first[fresh]
        visited = torch.cat((visited, unique[fresh])).sort().values
    return steps.to(out_device), first_action.to(out_device)


class OraclePolicy(TensorDictModuleBase):
    """A TensorDict policy that takes the first action of a shortest plan.

    Reads the ground-truth ``"pose"`` and ``"target_position"`` entries of
    :class:`~torchrl_stereonav.envs.StereoNavEnv` and writes ``"action"``. The
    env must be built with ``privileged_observations=True`` (the current pose is
    not an observation by default; ``target_position`` is always in the data). It
    replans every step (one breadth-first search per call), so it is meant for
    evaluation and tests, not for speed. A pose with the target already in the
    catch zone gets action 0; a pose with no plan within ``max_steps`` raises.

    Args:
        config: the env's config.

    Keyword Args:
        max_steps: search depth of each replanning.

    Examples:
        >>> from torchrl_stereonav import StereoNavEnv
        >>> env = StereoNavEnv(seed=0, privileged_observations=True)
        >>> td = env.rollout(50, OraclePolicy(env.config))
        >>> bool(td["next", "terminated"][-1]), bool(td["next", "lost"].any())
        (True, False)
    """

    in_keys = ["pose", "target_position"]
    out_keys = ["action"]

    def __init__(self, config: StereoNavConfig, *, max_steps: int = 40) -> None:
        super().__init__()
        self.config = config
        self.max_steps = max_steps

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pose = tensordict.get("pose", None)
        if pose is None:
            raise ValueError(
                "OraclePolicy reads the robot's current 'pose', which StereoNavEnv emits only with "
                "privileged_observations=True: build the env with StereoNavEnv(..., privileged_observations=True)"
            )
        result = plan(
            self.config,
            pose.reshape(-1, 3),
            tensordict.get("target_position").reshape(-1, 2),
            max_steps=self.max_steps,
        )
        if bool((result.steps < 0).any()):
            raise RuntimeError(
                f"the oracle found no plan of at most {self.max_steps} steps for some poses"
            )
        # Rows already holding the target (a finished episode waiting for the
        # others) get action 0; their episodes are over either way.
        action = result.first_action.clamp_min(0)
        tensordict.set("action", action.reshape(pose.shape[:-1]))
        return tensordict
