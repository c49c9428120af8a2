"""The greedy tests (the paper's epsilon = 1): fixed seeded start sets and their figures."""

from __future__ import annotations

import contextlib

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs import Compose, ExcludeTransform, Transform, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_stereonav.config import TIES, EvalConfig, check_choice
from torchrl_stereonav.core import as_array
from torchrl_stereonav.core import loop as fused_loop
from torchrl_stereonav.core.rng import TEST_STREAM, stream_keys
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig, StereoNavEnv, motion_table
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.statemap import alternating_turns
from torchrl_stereonav.tabular.exploration import PaperExploration
from torchrl_stereonav.tabular.q_table import TabularQ
from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer

__all__ = ["LOOP_TAIL", "evaluate", "evaluation_starts", "oracle_actions", "replay"]


def evaluation_starts(config: StereoNavConfig, n: int = EvalConfig.starts, seed: int = EvalConfig.seed) -> TensorDict:
    """A fixed, seeded set of ``n`` starts: ``TensorDict`` of ``[n]`` with ``start_pose`` and
    ``target_position``, the input of ``env.reset(starts, set_state=True)``."""
    td = StereoNavEnv(config, batch_size=[n], seed=seed).reset()
    return td.select("start_pose", "target_position").clone()


@torch.no_grad()
def evaluate(
    config: StereoNavConfig,
    quantizer: HybridStateQuantizer | None,
    q_module: torch.nn.Module,
    starts: TensorDict,
    *,
    max_steps: int | None = None,
    oracle_steps: torch.Tensor | None = None,
    observation_transform: Transform | None = None,
    greedy_prob: float = 1.0,
    seed: int = 0,
    ties: str = "random",
    return_actions: bool = False,
) -> dict | list[dict]:
    """Greedy tests (the paper's epsilon = 1: no exploration, no learning, no splits).

    From every start of ``starts``, until the catch or ``max_steps`` (default: the
    env's step cap). A table (a :class:`TabularQ` with a quantizer) is tested by the
    kernel :func:`torchrl_stereonav.core.loop.greedy_tests`, every run from every start
    in one call; otherwise (a network, an observation transform, ``greedy_prob < 1``)
    the test is one ``env.rollout`` of the training pipeline, ``TransformedEnv(StereoNavEnv,
    quantizer)`` and ``TensorDictSequential(q_module, PaperExploration)``, from every
    start at once, with a deep copy of the quantizer. Both never change the map, and
    with ``ties="first"`` both give the same tests (tested). In an ambiguous state the
    least bad action is taken; ties are broken by the runs' test streams keyed by
    ``seed`` (the same for every run). Mean
    steps count a failed test at ``max_steps``. With ``quantizer=None`` the Q
    module reads the observation itself (a network on the features).
    ``observation_transform`` (a fresh TorchRL transform, e.g. a
    :class:`~torchrl_stereonav.transforms.WidthEquivalence`) is applied before the
    map lookup. ``greedy_prob`` below 1 (a diagnostic, not the paper's test) adds
    the training rule's exploration. ``ties="first"`` breaks every tie to the lowest
    action index instead (the rollout runs under TorchRL's ``DETERMINISTIC``
    exploration type, and no random number is read; ``seed`` then plays no part).

    With a quantizer (or table) of R runs every run is tested on every start and
    the result is a list of R dicts.

    Returns:
        ``mean_steps``, ``success_rate``, ``mean_steps_success``, ``oracle_mean_steps``,
        ``steps_ratio_to_oracle``, ``spl``, ``caught_actions`` (how often each action was
        taken per caught test), ``failures`` (the failed tests by how their last 8 steps
        went: ``lost_loop``, every step lost the target and was undone; ``turn_loop``, turn
        left and right alternating; ``other``) and the per-start ``steps`` (-1: not caught);
        with ``return_actions`` also ``actions``, int64 ``[S, max_steps]``, each test's
        actions (-1 after its catch), which :func:`replay` turns into poses and images.
    """
    check_choice("ties", ties, TIES)
    if ties == "first" and greedy_prob != 1.0:
        raise ValueError(f"ties='first' is a test without exploration: it needs greedy_prob=1.0, got {greedy_prob!r}")
    runs = getattr(quantizer if quantizer is not None else q_module, "runs", None)
    n = starts.batch_size.numel()
    max_steps = max_steps if max_steps is not None else config.max_episode_steps
    test_config = config.replace(max_episode_steps=max_steps)
    if oracle_steps is None:
        oracle_steps = plan(config, starts.get("start_pose"), starts.get("target_position")).steps
    if (quantizer is not None and isinstance(q_module, TabularQ) and observation_transform is None
            and greedy_prob == 1.0):  # fmt: skip
        steps, actions, lost = _greedy_tests(test_config, quantizer, q_module, starts, max_steps, seed, ties)
    else:
        steps, actions, lost = _rollout_tests(test_config, quantizer, q_module, starts, max_steps, seed, ties,
                                              observation_transform, greedy_prob, runs)  # fmt: skip
    results = [_test_figures(row, oracle_steps.cpu(), max_steps, a, l, config.num_actions)
               for row, a, l in zip(steps.reshape(-1, n), actions, lost)]  # fmt: skip
    if return_actions:
        for result, taken in zip(results, _until_caught(actions.reshape(-1, n, max_steps), steps.reshape(-1, n),
                                                        max_steps)):  # fmt: skip
            result["actions"] = taken
    return results[0] if runs is None else results


@torch.no_grad()
def replay(config: StereoNavConfig, starts: TensorDict, actions: torch.Tensor, *, from_pixels: bool = False) -> TensorDict:
    """The poses (and camera images) along given tests: from each start of ``starts``
    (``[S]``), its actions ``[S, T]`` (-1: the test had ended) stepped through the env.

    Returns a ``TensorDict`` of ``[S, T + 1]``: ``pose`` (float64 ``[3]``, the start
    first; NaN once the test has ended), ``lost`` (the step before lost the target and
    was undone), ``caught`` and, with ``from_pixels``, ``pixels_left`` / ``pixels_right``
    (the env's renders; zero once ended).

    Examples:
        >>> config = StereoNavConfig()
        >>> starts = evaluation_starts(config, 2)
        >>> path = replay(config, starts, oracle_actions(config, starts, 30))
        >>> bool(path["caught"].any(-1).all()), torch.equal(path["pose"][:, 0], starts["start_pose"])
        (True, True)
    """
    if actions.dim() != 2 or actions.shape[0] != starts.batch_size.numel():
        raise ValueError(f"actions must be [S, T] for the {starts.batch_size.numel()} starts, got {list(actions.shape)}")
    n, length = actions.shape
    env = StereoNavEnv(config.replace(privileged_observations=True, from_pixels=from_pixels), batch_size=[n], seed=0)
    td = env.reset(starts.reshape(n).clone(), set_state=True)
    keys = ("pixels_left", "pixels_right") if from_pixels else ()
    poses, lost, caught = [td["pose"].clone()], [torch.zeros(n, dtype=torch.bool)], [torch.zeros(n, dtype=torch.bool)]
    images = {key: [td[key].clone()] for key in keys}
    ended = torch.zeros(n, dtype=torch.bool)
    for t in range(length):
        ended |= actions[:, t] < 0
        nxt = env.step(td.set("action", actions[:, t].clamp_min(0)))["next"]
        poses.append(torch.where(ended.unsqueeze(-1), float("nan"), nxt["pose"]))
        lost.append(nxt["lost"].reshape(n) & ~ended)
        caught.append(nxt["terminated"].reshape(n) & ~ended)
        for key in keys:
            images[key].append(torch.where(ended.view(n, 1, 1, 1), 0, nxt[key]))
        ended |= nxt["done"].reshape(n)
        td = nxt.exclude("reward", "done", "terminated", "truncated")
    out = TensorDict({"pose": torch.stack(poses, 1), "lost": torch.stack(lost, 1), "caught": torch.stack(caught, 1)},
                     batch_size=[n, length + 1])  # fmt: skip
    for key in keys:
        out.set(key, torch.stack(images[key], 1))
    return out


@torch.no_grad()
def oracle_actions(config: StereoNavConfig, starts: TensorDict, max_steps: int, *, search: int = 40) -> torch.Tensor:
    """The oracle's actions ``[S, max_steps]`` from each start: the first ``max_steps``
    actions of a shortest plan (searched up to ``search`` steps deep), replanned every step
    by :class:`~torchrl_stereonav.oracle.OraclePolicy`; -1 after the catch.

    Raises:
        ValueError: naming the starts with no plan of at most ``search`` steps.
    """
    from torchrl_stereonav.oracle import OraclePolicy

    n = starts.batch_size.numel()
    best = plan(config, starts.get("start_pose").reshape(n, 3), starts.get("target_position").reshape(n, 2),
                max_steps=search).steps  # fmt: skip
    if bool((best < 0).any()):
        raise ValueError(f"starts {(best < 0).nonzero().flatten().tolist()} have no plan of at most {search} steps: "
                         "pass a larger search")  # fmt: skip
    # A shortest plan from the next pose is one step shorter: replanning needs no deeper search.
    depth = max(int(best.max()), 1)
    env = StereoNavEnv(config.replace(privileged_observations=True), batch_size=[n], seed=0)
    start = env.reset(starts.reshape(n).clone(), set_state=True)
    rollout = env.rollout(min(max_steps, depth), OraclePolicy(config, max_steps=depth), tensordict=start,
                          auto_reset=False, break_when_any_done=False)  # fmt: skip
    steps = _caught_at(rollout.get(("next", "terminated")).reshape(n, -1))
    return _until_caught(rollout.get("action").reshape(n, -1), steps, max_steps)


def _caught_at(terminated: torch.Tensor) -> torch.Tensor:
    """The steps each test took to catch the target (over the last axis; -1: never)."""
    return torch.where(terminated.any(-1), terminated.long().argmax(-1) + 1, -1)


def _until_caught(actions: torch.Tensor, steps: torch.Tensor, length: int) -> torch.Tensor:
    """``actions [..., T]`` as ``[..., length]``, -1 from each test's catch (``steps``; -1:
    never caught, all kept) and past ``T``."""
    out = torch.full((*actions.shape[:-1], length), -1, dtype=torch.int64)
    kept = min(length, actions.shape[-1])
    out[..., :kept] = actions[..., :kept]
    end = torch.where(steps < 0, length, steps).unsqueeze(-1)
    return torch.where(torch.arange(length) >= end, -1, out)


def _greedy_tests(config, quantizer, q_module, starts, max_steps, seed, ties):
    """The greedy tests of a table, every run from every start in one kernel call
    (:func:`torchrl_stereonav.core.loop.greedy_tests`): ``(steps [R, S], actions, lost [R, S, T])``."""
    from torchrl_stereonav.core import physics

    cells = quantizer.map
    values = q_module.array()
    runs, n = values.shape[0], starts.batch_size.numel()
    pose = as_array(starts.get("start_pose"), np.float64, n, 3)
    target = as_array(starts.get("target_position"), np.float64, n, 2)
    steps = np.empty((runs, n), dtype=np.int64)
    actions = np.empty((runs, n, max_steps), dtype=np.int64)
    lost = np.empty((runs, n, max_steps), dtype=np.bool_)
    keys = stream_keys([seed] * runs, TEST_STREAM)
    fused_loop.greedy_tests(physics.task_params(config), motion_table(config).numpy(), pose, target, cells.d_low,
                            cells.table.numpy(), values, keys, ties == "random", max_steps, steps, actions, lost)  # fmt: skip
    return torch.from_numpy(steps), torch.from_numpy(actions), torch.from_numpy(lost)


def _rollout_tests(test_config, quantizer, q_module, starts, max_steps, seed, ties, observation_transform,
                   greedy_prob, runs):  # fmt: skip
    """The greedy tests as one ``env.rollout`` of the training pipeline (networks, transforms)."""
    config = test_config
    n = starts.batch_size.numel()
    device = torch.device("cpu")
    batch = [n] if runs is None else [runs, n]
    transforms = [t for t in (observation_transform, None if quantizer is None else quantizer.clone()) if t is not None]
    base = StereoNavEnv(test_config, batch_size=batch, seed=0, device=device)
    env = TransformedEnv(base, Compose(*transforms)) if transforms else base
    if config.from_pixels:  # a rollout would keep every image of every step: drop those still there
        images = [key for key in ("pixels_left", "pixels_right") if key in env.observation_spec.keys()]
        if images:
            env = TransformedEnv(env, ExcludeTransform(*images))
    ambiguous = "greedy" if greedy_prob == 1.0 else "random"
    if runs is None:
        rule = PaperExploration(greedy_prob=greedy_prob, ambiguous=ambiguous, seed=seed, stream=TEST_STREAM)
    else:
        rule = PaperExploration(greedy_prob=greedy_prob, ambiguous=ambiguous, seeds=[seed] * runs, stream=TEST_STREAM)
    policy = TensorDictSequential(q_module, rule)
    given = starts.to(device).expand(*batch) if runs is not None else starts.to(device)
    start = env.reset(given.clone(), set_state=True)
    with set_exploration_type(ExplorationType.DETERMINISTIC) if ties == "first" else contextlib.nullcontext():
        rollout = env.rollout(max_steps, policy, tensordict=start, auto_reset=False, break_when_any_done=False)
    terminated = rollout.get(("next", "terminated")).reshape(*batch, -1).cpu()
    steps = _caught_at(terminated)
    length = terminated.shape[-1]
    actions = rollout.get("action").reshape(-1, n, length).cpu()
    lost = rollout.get(("next", "lost")).reshape(-1, n, length).cpu()
    return steps, actions, lost


LOOP_TAIL = 8
"""Steps at the end of a failed test that :func:`evaluate` reads to say how it failed."""


def _test_figures(steps: torch.Tensor, oracle_steps: torch.Tensor, max_steps: int, actions: torch.Tensor,
                  lost: torch.Tensor, num_actions: int) -> dict:  # fmt: skip
    """The figures of one run's greedy tests (``actions`` and ``lost``: ``[n, T]``, the rollout's)."""
    success = steps >= 0
    counted = torch.where(success, steps, max_steps).double()
    # The oracle's figures are over the starts it planned (-1: beyond its depth or budget).
    planned = oracle_steps >= 0
    oracle = oracle_steps.double()
    # Success weighted by path length (Anderson et al. 2018): S * l / max(p, l).
    spl = torch.where(success, oracle / torch.maximum(counted, oracle), 0.0)[planned]
    oracle_mean = float(oracle[planned].mean()) if bool(planned.any()) else None
    # Per caught test, how often each action was taken (None when none was caught).
    taken = (torch.arange(actions.shape[-1]) < steps.unsqueeze(-1)) & success.unsqueeze(-1)
    counts = torch.bincount(actions[taken].long(), minlength=num_actions).double()
    caught_actions = (counts / success.sum()).tolist() if bool(success.any()) else None
    # How the failed tests end (their last LOOP_TAIL steps): a lost loop (every step lost the
    # target and was undone: the greedy action, chosen again at the unchanged state), a turn
    # loop (turn left / turn right alternating), or otherwise (no catch within max_steps).
    tail = min(LOOP_TAIL, actions.shape[-1])
    end, end_lost = actions[:, actions.shape[-1] - tail:], lost[:, lost.shape[-1] - tail:]
    looped = ~success & (tail >= 2)  # a loop takes two steps at least
    lost_loop = looped & end_lost.all(-1)
    turn_loop = looped & ~lost_loop & alternating_turns(end)
    return {
        "mean_steps": float(counted.mean()),
        "success_rate": float(success.double().mean()),
        "mean_steps_success": float(steps[success].double().mean()) if bool(success.any()) else None,
        "oracle_mean_steps": oracle_mean,
        "steps_ratio_to_oracle": float(counted[planned].mean()) / oracle_mean if oracle_mean else None,
        "spl": float(spl.mean()) if oracle_mean else None,
        "oracle_unplanned": int((~planned).sum()),
        "caught_actions": caught_actions,
        "failures": {"lost_loop": int(lost_loop.sum()), "turn_loop": int(turn_loop.sum()),
                     "other": int((~success).sum() - lost_loop.sum() - turn_loop.sum())},
        "steps": steps.tolist(),
    }
