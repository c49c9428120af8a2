"""The online learning loop, greedy evaluation and checkpoints shared by the recipes.

Data flow of one loop step (``B`` robots, TorchRL all the way)::

    td = env.step_and_maybe_reset(td)    StereoNavEnv, then HybridStateQuantizer.lookup ("state_index")
    policy(td_next)                      TabularQ -> PaperExploration: a' at s' (or a fresh start)
    learner.update(transition)           Watkins Q(lambda), a' under ("next", "action")
    trigger.observe / split              fail/succeed lists; ambiguous states, action loops
    logger / replay buffer               per-episode scalars; every transition, bounded storage
"""

from __future__ import annotations

import dataclasses
import io
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv
from tqdm import tqdm

from torchrl_stereonav import _single_robot
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig, StereoNavEnv
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.tabular.exploration import PaperExploration
from torchrl_stereonav.tabular.q_table import TabularQ
from torchrl_stereonav.tabular.qlambda import WatkinsQLambda
from torchrl_stereonav.tabular.splitting import SplitTrigger
from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer

__all__ = [
    "AgentConfig",
    "OnlineTrainer",
    "evaluate",
    "evaluation_starts",
    "load_checkpoint",
    "save_checkpoint",
]

_CHECKPOINT_FORMAT = "torchrl_stereonav.trainer/1"


@dataclass(frozen=True)
class AgentConfig:
    """The learning agent. Defaults: the paper's Figure 6 run.

    Attributes:
        n_x: uniform ``x_left`` segments of the static map (paper: 10).
        n_d: logarithmic ``d'`` regions (paper: 7).
        alpha, gamma, lam: Q(lambda) step size, discount, trace decay (paper: 0.6, 0.9, 0.8).
        greedy_prob: probability of the greedy action (the paper's epsilon, 0.8).
        trace: ``"accumulating"`` (paper) or ``"replacing"``.
        loop_window: alternating-turn length that triggers a split (None: never).
        split: split cells at all (False gives the static map only).
        forgive_clean: reset inherited negative values of succeed-only actions after a split.
        max_cells: capacity of the map.
        loop_as_failure: experiment, not the paper (see :class:`SplitTrigger`).
        alpha_visits: experiment, not the paper: a step size decaying with the visits
            of each (cell, action) (see :class:`WatkinsQLambda`); None keeps alpha constant.
    """

    n_x: int = 10
    n_d: int = 7
    alpha: float = 0.6
    gamma: float = 0.9
    lam: float = 0.8
    greedy_prob: float = 0.8
    trace: str = "accumulating"
    loop_window: int | None = 4
    split: bool = True
    forgive_clean: bool = True
    max_cells: int = 4096
    loop_as_failure: bool = False
    alpha_visits: int | None = None


class OnlineTrainer:
    """Online tabular Watkins Q(lambda) with the hybrid map on a StereoNavEnv.

    Builds the map, table, exploration rule, learner and split trigger from an
    :class:`AgentConfig` and runs :meth:`run`. The loop steps the base env and
    looks cells up with the quantizer (the same ids as the quantizer as a
    transform, without the transform machinery's per-step cost); ``trainer.env``
    is the base env with the quantizer as a TorchRL transform, for rollouts,
    collectors and spec checks. One seed fixes everything: the env's generator
    draws the starts and every exploration choice.

    One robot on the CPU (the paper's setting) runs the loop's own arithmetic on
    Python numbers (``torchrl_stereonav._single_robot``), as the env does its
    geometry: the env is still stepped with ``step_and_maybe_reset``, and the
    results (tables, map, traces, records, replay-buffer contents) are bit for bit
    those of the tensor loop used for batches, other devices, networks and
    observation transforms (tested).

    Args:
        env: the simulator (``batch_size`` ``()`` or ``[B]``; B robots share the table).
        agent: the agent's settings.

    Keyword Args:
        logger: any TorchRL logger; per finished episode it gets ``train/episode_steps``,
            ``train/episode_return``, ``train/lost``, ``map/num_cells`` and
            ``map/splits`` against the frame count.
        replay_buffer: a TensorDict replay buffer that receives every transition.
        q_module: a network writing ``action_value`` (e.g. an MLP on ``physical_state``)
            to use instead of the table; the exploration rule, the loop and the
            learner stay the same (semi-gradient Watkins Q(lambda)), and nothing is
            split (a network has no cells). Choose ``agent.alpha`` for it.
        observation_transform: applied to every observation before the map lookup,
            e.g. a :class:`~torchrl_stereonav.transforms.TargetDetector` to learn from
            the stereo images (with ``from_pixels=True``) instead of the analytic columns.

    Examples:
        >>> trainer = OnlineTrainer(StereoNavEnv(seed=0))
        >>> episodes = trainer.run(episodes=3)
        >>> len(episodes), trainer.quantizer.num_cells >= 70
        (3, True)
    """

    def __init__(
        self,
        env: StereoNavEnv,
        agent: AgentConfig | None = None,
        *,
        logger: Any | None = None,
        replay_buffer: Any | None = None,
        observation_transform: Callable[[TensorDictBase], TensorDictBase] | None = None,
        q_module: torch.nn.Module | None = None,
    ) -> None:
        agent = agent if agent is not None else AgentConfig()
        self.observation_transform = observation_transform
        cfg = env.config
        self.agent, self.base_env, self.logger, self.replay_buffer = agent, env, logger, replay_buffer
        self.quantizer = HybridStateQuantizer(
            agent.n_x, agent.n_d, image_width=cfg.image_width, num_actions=cfg.num_actions,
            max_cells=agent.max_cells,
        )  # fmt: skip
        # The quantizer is applied by its lookup on the base env's outputs rather than
        # as a TransformedEnv transform: the same state_index (tested), without the
        # transform machinery's per-step clone and passes, which cost about as much
        # as the env step itself for one robot. ``self.env`` offers the transformed
        # env for anything else (rollouts, collectors, check_env_specs).
        self.env = TransformedEnv(env, self.quantizer)
        self.tabular = q_module is None
        self.q = TabularQ(self.quantizer.num_cells, cfg.num_actions).to(env.device) if self.tabular else q_module
        self.exploration = PaperExploration(greedy_prob=agent.greedy_prob, generator=env.generator)
        self.learner = WatkinsQLambda(self.q, alpha=agent.alpha, gamma=agent.gamma, lam=agent.lam,
                                      trace=agent.trace, alpha_visits=agent.alpha_visits)  # fmt: skip
        self.trigger = SplitTrigger(
            self.quantizer, self.q, self.learner, loop_window=agent.loop_window,
            split_ambiguous=agent.split, forgive_clean=agent.forgive_clean,
            loop_as_failure=agent.loop_as_failure,
        ) if self.tabular else None  # fmt: skip
        self.frames = 0
        self.episodes = 0
        self._td: TensorDictBase | None = None
        self._single: _single_robot.SingleRobotLoop | None = None  # the one-robot fast path
        rows = env.batch_size.numel()
        self._episode_steps = torch.zeros(rows, dtype=torch.int64)
        self._episode_return = torch.zeros(rows, dtype=torch.float64)
        self._episode_lost = torch.zeros(rows, dtype=torch.int64)

    def _act(self, td: TensorDictBase) -> TensorDictBase:
        # The table (or network), then the exploration rule, called directly rather
        # than through a TensorDictSequential (~30 us a call on one robot).
        return self.exploration(self.q(td))

    def _index(self, td: TensorDictBase) -> TensorDictBase:
        if self.observation_transform is not None:
            td = self.observation_transform(td)
        td.set("state_index", self.quantizer.lookup(td.get("physical_state")))
        return td

    def _start(self) -> None:
        self._td = self._act(self._index(self.base_env.reset()))

    def run(self, *, episodes: int | None = None, frames: int | None = None,
            progress: bool = False) -> list[dict]:  # fmt: skip
        """Learns until ``episodes`` more episodes have ended (or ``frames`` more steps).

        Returns one record per finished episode: ``steps``, ``return``, ``lost``,
        ``caught``, ``num_cells`` and ``frame``.
        """
        if (episodes is None) == (frames is None):
            raise ValueError("give exactly one of episodes or frames")
        goal = episodes if episodes is not None else frames
        if isinstance(goal, bool) or not isinstance(goal, int) or goal < 0:
            raise ValueError(f"episodes / frames must be an int >= 0, got {goal!r}")
        if self._td is None:
            self._start()
        bar = tqdm(total=goal, disable=not progress, desc="episodes" if episodes is not None else "frames")
        if _single_robot.eligible(self):
            if self._single is None:
                self._single = _single_robot.SingleRobotLoop(self)
            self._single.pull()
            try:
                records = self._run_single(goal, episodes is not None, bar)
            finally:
                self._single.push()
        else:
            records = self._run_batched(goal, episodes is not None, bar)
        bar.close()
        return records

    def _run_single(self, goal: int, count_episodes: bool, bar: tqdm) -> list[dict]:
        """The loop of :meth:`run` for one CPU robot (``_single_robot``: the same results)."""
        single, records, start_frames = self._single, [], self.frames
        while (len(records) if count_episodes else self.frames - start_frames) < goal:
            caught = single.step()
            if caught is not None:
                records.append(self._finish_episode(caught, *single.finish_episode()))
                if count_episodes:
                    bar.update(1)
            if not count_episodes:
                bar.update(1)
        return records

    def _run_batched(self, goal: int, count_episodes: bool, bar: tqdm) -> list[dict]:
        """The loop of :meth:`run` on tensors (any batch size, device and Q module)."""
        rows = self.base_env.batch_size.numel()
        records: list[dict] = []
        start_frames = self.frames
        while (len(records) if count_episodes else self.frames - start_frames) < goal:
            transition, td_next = self.base_env.step_and_maybe_reset(self._td)
            self._index(transition.get("next"))
            self._act(self._index(td_next))
            transition.set(("next", "action"), td_next.get("action"))
            self.learner.update(transition)
            cells = self.trigger.observe(transition) if self.trigger is not None else None
            if cells is not None and cells.numel() and self.trigger.split(cells):
                td_next.set("state_index", self.quantizer.lookup(td_next.get("physical_state")))
            if self.replay_buffer is not None:
                self.replay_buffer.extend(transition.reshape(-1))
            self.frames += rows
            nxt = transition.get("next")
            self._episode_steps += 1
            self._episode_return += nxt.get("reward").reshape(-1).double().cpu()
            self._episode_lost += nxt.get("lost").reshape(-1).long().cpu()
            done = nxt.get("done").reshape(-1).cpu()
            for row in done.nonzero().flatten().tolist():
                caught = bool(nxt.get("terminated").reshape(-1)[row])
                episode = int(self._episode_steps[row]), float(self._episode_return[row]), int(self._episode_lost[row])
                self._episode_steps[row], self._episode_return[row], self._episode_lost[row] = 0, 0.0, 0
                records.append(self._finish_episode(caught, *episode))
                if count_episodes:
                    bar.update(1)
                    if len(records) >= goal:
                        break
            if not count_episodes:
                bar.update(rows)
            self._td = td_next
        return records

    def _finish_episode(self, caught: bool, steps: int, ret: float, lost: int) -> dict:
        self.episodes += 1
        record = {
            "episode": self.episodes,
            "frame": self.frames,
            "steps": steps,
            "return": ret,
            "lost": lost,
            "caught": caught,
            "num_cells": self.quantizer.num_cells,
            "splits": self.trigger.splits if self.trigger is not None else 0,
        }
        if self.logger is not None:
            for key, name in (("steps", "train/episode_steps"), ("return", "train/episode_return"),
                              ("lost", "train/lost"), ("num_cells", "map/num_cells"),
                              ("splits", "map/splits")):  # fmt: skip
                self.logger.log_scalar(name, float(record[key]), step=self.frames)
        return record

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything needed to continue exactly: map, table, traces, env and RNG state."""
        if self._td is None:
            self._start()
        return {
            "format": _CHECKPOINT_FORMAT,
            "agent": dataclasses.asdict(self.agent),
            "quantizer": self.quantizer.state_dict(),
            "q": self.q.state_dict(),
            "learner": self.learner.state_dict(),
            "trigger": self.trigger.state_dict() if self.trigger is not None else {},
            "env": self.base_env.sim_state(),
            "td": self._td.cpu().to_dict(),
            "counters": {"frames": self.frames, "episodes": self.episodes},
            "episode": {
                "steps": self._episode_steps.clone(),
                "return": self._episode_return.clone(),
                "lost": self._episode_lost.clone(),
            },
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`; raises ``ValueError`` on a mismatched checkpoint."""
        if not isinstance(state, dict) or state.get("format") != _CHECKPOINT_FORMAT:
            raise ValueError(
                f"not a {_CHECKPOINT_FORMAT} checkpoint (format={getattr(state, 'get', lambda k: None)('format')!r})"
            )
        # Fields added to AgentConfig after a checkpoint was written take their defaults.
        saved_agent = {**dataclasses.asdict(AgentConfig()), **state["agent"]}
        if saved_agent != dataclasses.asdict(self.agent):
            raise ValueError(f"checkpoint agent {state['agent']} differs from this trainer's {self.agent}")
        self.quantizer.load_state_dict(state["quantizer"])
        self.q.load_state_dict(state["q"])
        if self.tabular and self.q.num_cells != self.quantizer.num_cells:
            raise ValueError(
                f"checkpoint table has {self.q.num_cells} rows but its map {self.quantizer.num_cells} cells"
            )
        self.learner.load_state_dict(state["learner"])
        if self.trigger is not None:
            self.trigger.load_state_dict(state["trigger"])
        self.base_env.load_sim_state(state["env"])
        self._td = TensorDict(state["td"], batch_size=self.base_env.batch_size).to(self.base_env.device)
        self.frames, self.episodes = int(state["counters"]["frames"]), int(state["counters"]["episodes"])
        self._episode_steps = state["episode"]["steps"].clone()
        self._episode_return = state["episode"]["return"].clone()
        self._episode_lost = state["episode"]["lost"].clone()


def save_checkpoint(trainer: OnlineTrainer, path: str | os.PathLike) -> None:
    """Writes the trainer's :meth:`~OnlineTrainer.state_dict` (tensors and plain data only)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(trainer.state_dict(), path)


def load_checkpoint(trainer: OnlineTrainer, path: str | os.PathLike) -> None:
    """Loads a checkpoint into ``trainer`` without executing code (``weights_only=True``).

    Raises:
        ValueError: if the file is not a readable checkpoint, or was made by a
            different agent or env.
    """
    try:
        data = Path(path).read_bytes()
        state = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as error:
        # weights_only refuses anything but tensors and plain data, so no code runs.
        raise ValueError(f"cannot read checkpoint {str(path)!r}: {error}") from None
    try:
        trainer.load_state_dict(state)
    except (KeyError, TypeError, RuntimeError) as error:
        raise ValueError(f"corrupted or mismatched checkpoint {str(path)!r}: {error!r}") from None


# ----------------------------------------------------------------------------- evaluation
def evaluation_starts(config: StereoNavConfig, n: int = 100, seed: int = 2024) -> TensorDict:
    """A fixed, seeded set of ``n`` start poses (and targets): ``TensorDict`` of ``[n]``."""
    td = StereoNavEnv(config, batch_size=[n], seed=seed).reset()
    return td.select("pose", "target_position").clone()


@torch.no_grad()
def evaluate(
    config: StereoNavConfig,
    quantizer: HybridStateQuantizer | None,
    q_module: torch.nn.Module,
    starts: TensorDict,
    *,
    max_steps: int | None = None,
    oracle_steps: torch.Tensor | None = None,
    observation_transform: Callable[[TensorDictBase], TensorDictBase] | None = None,
    greedy_prob: float = 1.0,
) -> dict:
    """Greedy tests (the paper's epsilon = 1: no exploration, no learning, no splits).

    Runs every start of ``starts`` once, batched, until the catch or ``max_steps``
    (default: the env's step cap). In an ambiguous state the least bad action is
    taken. Mean steps count a failed test at ``max_steps``. With ``quantizer=None``
    the Q module reads the observation itself (a network on the features).
    ``observation_transform``
    (e.g. a fresh :class:`~torchrl_stereonav.transforms.WidthEquivalence`) is
    applied to every observation before the map lookup. ``greedy_prob`` below 1
    (a diagnostic, not the paper's test) adds the training rule's exploration.

    Returns:
        ``mean_steps``, ``success_rate``, ``mean_steps_success``, ``oracle_mean_steps``,
        ``steps_ratio_to_oracle`` and the per-start ``steps`` (-1: not caught).
    """
    n = starts.batch_size.numel()
    max_steps = max_steps if max_steps is not None else config.max_episode_steps
    env = StereoNavEnv(config.replace(max_episode_steps=max_steps), batch_size=[n], seed=0)
    td = env.reset(starts.clone(), set_state=True)
    transform = observation_transform if observation_transform is not None else (lambda t: t)
    if observation_transform is not None and hasattr(observation_transform, "_reset"):
        td = observation_transform._reset(None, td)  # a stateful transform starts afresh
        transform = observation_transform.forward
    else:
        td = transform(td)
    policy = PaperExploration(greedy_prob=greedy_prob, ambiguous="greedy" if greedy_prob == 1.0 else "random",
                              generator=torch.Generator().manual_seed(0))  # fmt: skip
    steps = torch.full((n,), -1, dtype=torch.int64)
    for t in range(max_steps):
        if quantizer is not None:
            td.set("state_index", quantizer.lookup(td.get("physical_state")))
        policy(q_module(td))
        out = env.step(td).get("next")
        caught = out.get("terminated").reshape(-1).cpu() & (steps < 0)
        steps[caught] = t + 1
        if bool((steps >= 0).all()):
            break
        td = transform(out.exclude("reward", "done", "terminated", "truncated"))
    if oracle_steps is None:
        oracle_steps = plan(config, starts.get("pose"), starts.get("target_position")).steps
    success = steps >= 0
    counted = torch.where(success, steps, max_steps).double()
    oracle_mean = float(oracle_steps.double().mean())
    return {
        "mean_steps": float(counted.mean()),
        "success_rate": float(success.double().mean()),
        "mean_steps_success": float(steps[success].double().mean()) if bool(success.any()) else None,
        "oracle_mean_steps": oracle_mean,
        "steps_ratio_to_oracle": float(counted.mean()) / oracle_mean,
        "steps": steps.tolist(),
    }
