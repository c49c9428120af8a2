"""The online learning loop, greedy evaluation and checkpoints shared by the recipes.

Runs are a batch dimension. A trainer on a ``StereoNavEnv`` of batch ``[R, B]``
trains R independent runs of B robots each as one tensor program: every run has
its own map, table, traces, visit counts, trigger counters, episode counters,
exploration stream and start draws, and its results depend only on its seed.

Two loops run the same algorithm. The fused loop (the default for a table) is
:func:`torchrl_stereonav.core.loop.train_chunk`: K steps of every component's kernel
per call, over the components' own arrays, yielding episode records (and, with a
replay buffer, transitions) after each chunk. The step-by-step loop
(``run(..., fused=False)``) is one TorchRL step at a time (``R x B`` robots)::

    env = TransformedEnv(StereoNavEnv, HybridStateQuantizer)     "state_index"
    policy = TensorDictSequential(TabularQ, PaperExploration)     a' at s' (or a fresh start)
    transition, td = env.step_and_maybe_reset(td); policy(td)
    learner.update(transition)           Watkins Q(lambda), a' under ("next", "action")
    trigger.observe / split              fail/succeed lists; ambiguous states, action loops
    logger / replay buffer               per-episode scalars; every transition, bounded storage

Both give bit-identical tables, maps, traces, streams and records (tested). Greedy
tests (:func:`evaluate`) of a table are the kernel
:func:`torchrl_stereonav.core.loop.greedy_tests`, all runs and starts in one call;
with a network or an observation transform they are ``env.rollout`` calls of the
same pipeline from given starts.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import Compose, Transform, TransformedEnv
from tqdm import tqdm

from torchrl_stereonav._checks import check_tensor
from torchrl_stereonav._io import config_to_dict
from torchrl_stereonav.config import AgentConfig
from torchrl_stereonav.core import as_array
from torchrl_stereonav.core import loop as fused_loop
from torchrl_stereonav.core.arrays import Buffers, Pending, Progress
from torchrl_stereonav.envs.stereo_nav import StereoNavEnv
from torchrl_stereonav.tabular.agent import TabularAgent
from torchrl_stereonav.tabular.loss import learn_step
from torchrl_stereonav.training.state import cat_records, log_records, records_from_rows, select_run
from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer

__all__ = ["OnlineTrainer"]

_CHECKPOINT_FORMAT = "torchrl_stereonav.trainer/4"
_CHUNK_ROBOT_STEPS = 1 << 16  # robot-steps of one fused chunk: ~10 ms, then records, logs and ``stop``
_GROUP_STEPS = 4096  # the most steps of a chunk whose records buffer holds every episode end


class OnlineTrainer:
    """Online tabular Watkins Q(lambda) with the hybrid map, for R runs of B robots.

    Trains a :class:`~torchrl_stereonav.tabular.TabularAgent` built from an
    :class:`~torchrl_stereonav.config.AgentConfig` (``trainer.tabular_agent``: the map,
    table, exploration rule, learner and split trigger, also as ``trainer.quantizer``,
    ``.q``, ``.exploration``, ``.learner``, ``.trigger``) through :meth:`run`. The env
    defines the runs: batch ``()`` or ``[B]`` is one run (``runs`` is None and
    counters are ints), ``[R, B]`` is R runs (``runs == R``; counters are per run),
    seeded with ``env.seeds``. Run ``r``'s starts and exploration come from its own
    counter-based streams keyed by ``env.seeds[r]`` (:mod:`torchrl_stereonav.core.rng`),
    so run ``r`` of a batch is bit-identical to the same seed trained alone (table,
    map, records, tests), whatever the other runs. The tabular core (map, table,
    traces) lives on the CPU; the env's outputs may live on any device.

    :meth:`run` trains a table through the fused loop, or with ``fused=False`` (and
    always with an observation transform) steps ``trainer.env``
    (``TransformedEnv(env, quantizer)``) with TorchRL's ``step_and_maybe_reset`` and
    acts with ``trainer.policy`` (``TensorDictSequential(TabularQ, PaperExploration)``);
    the two give the same results. :meth:`run` stops each run when it reaches its
    goal: runs that are done stand still (TorchRL's ``"_step"`` partial steps: no env
    step, no update, no random draw) while the others go on. Episode goals add up over calls, and every robot whose episode
    ended in the step that reached the goal is finished and recorded, so
    ``run(episodes=118); run(episodes=182)`` equals ``run(episodes=300)`` at any B.

    Args:
        env: the simulator (``batch_size`` ``()``, ``[B]`` or ``[R, B]``).
        agent: the agent's settings.

    Keyword Args:
        logger: any TorchRL logger; per finished episode it gets ``train/episode_steps``,
            ``train/episode_return``, ``train/lost``, ``map/num_cells`` and
            ``map/splits`` against the run's frame count (prefixed ``seed{s}/`` with runs).
        replay_buffer: a TensorDict replay buffer that receives every transition (with
            runs, each carries its ``"run"``). Its cell ids go stale as the map splits:
            give the buffer ``transform=StateIndexRelookup(trainer.quantizer)`` to sample
            them looked up in the current map. The fused loop stores the learner's keys
            (``physical_state``, ``state_index``, ``action``, ``ambiguous`` and under
            ``"next"`` ``physical_state``, ``state_index``, ``reward``, ``terminated``,
            ``truncated``, ``done``, ``lost``); the step-by-step loop every entry.
        observation_transform: a TorchRL transform applied before the map lookup, e.g.
            a :class:`~torchrl_stereonav.transforms.TargetDetector` to learn from the
            stereo images (with ``from_pixels=True``) instead of the analytic columns.

    Examples:
        >>> trainer = OnlineTrainer(StereoNavEnv(seed=0))
        >>> episodes = trainer.run(episodes=3)
        >>> len(episodes), trainer.quantizer.num_cells >= 70
        (3, True)
        >>> runs = OnlineTrainer(StereoNavEnv(batch_size=[4, 1], seed=[0, 1, 2, 3]))
        >>> records = runs.run(episodes=2)
        >>> runs.episodes
        [2, 2, 2, 2]
    """

    def __init__(
        self,
        env: StereoNavEnv,
        agent: AgentConfig | None = None,
        *,
        logger: Any | None = None,
        replay_buffer: Any | None = None,
        observation_transform: Transform | None = None,
    ) -> None:
        if not isinstance(env, StereoNavEnv):
            raise TypeError(
                f"env must be a StereoNavEnv (batch (), [B] or [R, B]), got {type(env).__name__}; "
                "runs and robots are the env's batch dimensions, not a batched TorchRL env"
            )
        agent = agent if agent is not None else AgentConfig()
        if not isinstance(agent, AgentConfig):
            raise TypeError(f"agent must be an AgentConfig, got {type(agent).__name__}")
        if observation_transform is not None and not isinstance(observation_transform, Transform):
            raise TypeError(f"observation_transform must be a TorchRL Transform, got {observation_transform!r}")
        self.agent, self.base_env, self.logger, self.replay_buffer = agent, env, logger, replay_buffer
        self.runs = env.num_runs if env.batch_dims == 2 else None
        self.num_runs = env.num_runs
        self.robots = env.batch_size[-1] if env.batch_dims else 1
        self.seeds = env.seeds
        self._seed_array = np.array(self.seeds, dtype=np.uint64)  # a record's seed: seeds[run]
        # the map, table, exploration, learner and trigger, wired (the env holds none of it)
        self.tabular_agent = TabularAgent(agent, seeds=self.seeds, runs=self.runs, num_actions=env.config.num_actions,
                                          image_width=env.config.image_width)  # fmt: skip
        parts = self.tabular_agent
        self.quantizer, self.q, self.exploration = parts.quantizer, parts.q, parts.exploration
        self.learner, self.trigger = parts.learner, parts.trigger
        transform = self.quantizer if observation_transform is None else Compose(observation_transform, self.quantizer)
        self.env = TransformedEnv(env, transform)
        self.observation_transform = observation_transform
        self.policy = TensorDictSequential(self.q, self.exploration)
        runs, rows = self.num_runs, env.batch_size.numel()
        self._frames = torch.zeros(runs, dtype=torch.int64)
        self._episodes = torch.zeros(runs, dtype=torch.int64)
        self._episode_goal = torch.zeros(runs, dtype=torch.int64)  # episode goals add up over calls
        self._episode_steps = torch.zeros(rows, dtype=torch.int64)
        self._episode_return = torch.zeros(rows, dtype=torch.float64)
        self._episode_lost = torch.zeros(rows, dtype=torch.int64)
        self._td: TensorDictBase | None = None
        self._shares: list[np.ndarray] = []  # the learner's scratch for the fused loop's other threads
        self._run_ids = torch.arange(runs, device=env.device).view(-1, 1).expand(runs, self.robots).reshape(
            env.batch_size)  # fmt: skip

    # ------------------------------------------------------------------ counters
    def _per_run(self, values: torch.Tensor) -> int | list[int]:
        return int(values[0]) if self.runs is None else values.tolist()

    @property
    def frames(self) -> int | list[int]:
        """Robot-steps taken (per run with runs)."""
        return self._per_run(self._frames)

    @property
    def episodes(self) -> int | list[int]:
        """Finished episodes (per run with runs)."""
        return self._per_run(self._episodes)

    @property
    def run_frames(self) -> list[int]:
        """Robot-steps taken by each run (a list of ``num_runs`` ints, also without runs)."""
        return self._frames.tolist()

    @property
    def run_episodes(self) -> list[int]:
        """Finished episodes of each run (a list of ``num_runs`` ints)."""
        return self._episodes.tolist()

    def _start(self) -> None:
        self._td = self.policy(self.env.reset())

    def _mask(self, runs: torch.Tensor) -> torch.Tensor:
        """The robots' ``"_step"`` mask of a per-run bool ``[R]`` (the env's batch shape)."""
        return runs.to(self.base_env.device).view(-1, 1).expand(self.num_runs, self.robots).reshape(
            self.base_env.batch_size)  # fmt: skip

    # ------------------------------------------------------------------ loop
    @property
    def episode_goal(self) -> int | list[int]:
        """The episode count :meth:`run` works towards (per run with runs): the sum of the
        ``episodes`` asked for so far. Above :attr:`episodes` after a stopped run."""
        return self._per_run(self._episode_goal)

    @property
    def can_fuse(self) -> bool:
        """Whether :meth:`run` can take the fused loop: no observation transform."""
        return self.observation_transform is None

    def run(self, *, episodes: int | None = None, frames: int | None = None,
            progress: bool = False, stop: Callable[[], bool] | None = None, fused: bool | None = None,
            chunk: int | None = None, threads: int | None = None) -> TensorDict:  # fmt: skip
        """Learns until every run has finished ``episodes`` more episodes (or taken ``frames`` more steps).

        ``stop`` (e.g. a Ctrl-C flag) is asked before every step (every chunk of the fused
        loop); when it says True the call returns at that step boundary, a consistent state
        to checkpoint. The episode goal stays: ``run(episodes=0)`` later finishes it,
        exactly as if never stopped (with ``frames``, the rest of the frames are dropped).

        ``fused``: None (the default) takes the fused loop where :attr:`can_fuse`, True
        insists on it, False steps through TorchRL. ``chunk``: steps per fused kernel call
        (default: about 65,536 robot-steps); no chunk size changes a result. ``threads``:
        how many threads the fused loop steps groups of runs in (default: the CPUs this
        process may use, at most one per run; one with a replay buffer, whose transitions
        keep the order of one step after another); no thread count changes a result.

        Returns the records of the finished episodes, a TensorDict of batch ``[episodes]``
        in the order they ended, one column per key: ``run``, ``seed`` (uint64),
        ``episode``, ``frame``, ``steps``, ``return`` (float64), ``lost``, ``caught``
        (bool), ``num_cells`` and ``splits`` (``frame``, ``num_cells`` and ``splits`` of
        that run); the others int64.
        """
        if stop is not None and not callable(stop):
            raise TypeError(f"stop must be a callable returning a bool, got {stop!r}")
        if (episodes is None) == (frames is None):
            raise ValueError("give exactly one of episodes or frames")
        goal = episodes if episodes is not None else frames
        if isinstance(goal, bool) or not isinstance(goal, int) or goal < 0:
            raise ValueError(f"episodes / frames must be an int >= 0, got {goal!r}")
        if fused is None:
            fused = self.can_fuse
        if fused and not self.can_fuse:
            raise ValueError("fused=True needs no observation transform (a transform steps through TorchRL: "
                             "fused=False)")  # fmt: skip
        if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
            raise ValueError(f"chunk must be an int >= 1 (steps per fused kernel call), got {chunk!r}")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be an int >= 1 (threads of the fused loop), got {threads!r}")
        if threads is None:
            threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        if self._td is None:
            self._start()
        if episodes is not None:
            self._episode_goal += episodes
            target, counter = self._episode_goal, self._episodes
        else:
            target, counter = self._frames + frames, self._frames
        total = int((target - counter).clamp_min(0).sum())
        bar = tqdm(total=total, disable=not progress, desc="episodes" if episodes is not None else "frames")
        records: list[TensorDict] = []
        if fused:
            self._run_fused(target, counter, frames is not None, bar, stop, records, chunk, threads)
        while not fused:
            before = counter.clone() if not bar.disable else counter
            active = counter < target
            if not bool(active.any()) or (stop is not None and stop()):
                break
            self._step(None if bool(active.all()) else active, records)
            if not bar.disable:
                bar.update(int((torch.minimum(counter, target) - torch.minimum(before, target)).sum()))
        if frames is not None:  # the next episode goal counts from here
            self._episode_goal = self._episodes.clone()
        bar.close()
        return cat_records(records)

    def _run_fused(self, target: torch.Tensor, counter: torch.Tensor, count_frames: bool, bar, stop,
                   records: list[TensorDict], chunk: int | None, threads: int) -> None:  # fmt: skip
        """:meth:`run` through :func:`torchrl_stereonav.core.loop.train_chunk`, chunk by chunk.

        With ``threads > 1`` (and no replay buffer) the runs are cut into that many
        contiguous groups, one kernel call each per chunk, in threads (the kernel releases
        the GIL). Runs never interact, so every run steps exactly as in one call; the
        groups' records are put back in the order one call writes them, (step, row)."""
        env, rows, robots = self.base_env, self.base_env.batch_size.numel(), self.robots
        td = self._td
        pending = Pending(*[as_array(td.get(key), dtype, rows, *shape).copy()  # copies: the kernel steps them in place
                            for key, shape, dtype in (("physical_state", (2,), np.int64), ("state_index", (), np.int64),
                                                      ("action", (), np.int64), ("ambiguous", (), np.bool_),
                                                      ("lost", (), np.bool_), ("action_value", (-1,), np.float64))])  # fmt: skip
        steps = chunk if chunk is not None else max(1, _CHUNK_ROBOT_STEPS // rows)
        self.learner.reserve(rows, env.config.max_episode_steps)  # traces end with their episodes
        self.trigger.ensure_rows(rows)
        store = self.replay_buffer is not None
        num_groups = 1 if store else max(1, min(threads, self.num_runs))
        if num_groups > 1:
            steps = min(steps, _GROUP_STEPS)  # no group's records buffer can fill: all take the same steps
        bounds = np.linspace(0, self.num_runs, num_groups + 1).round().astype(np.int64)
        groups = list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))
        group_records = [np.empty((max(2 * rows, min(steps, _GROUP_STEPS) * (last - first) * robots),
                                   len(fused_loop.RECORD_FIELDS))) for first, last in groups]  # fmt: skip
        transitions = np.empty((steps * rows if store else 0, len(fused_loop.TRANSITION_FIELDS)))
        cuts = self.trigger.cuts  # None compiles the kernel without the list cuts (a count-based run)
        refused = self.trigger.refused.clone()
        learner = self.learner.arrays()
        own = self.learner.shares()
        shares = [own] + self._thread_shares(own, num_groups - 1)
        progress = Progress(self._episode_steps.numpy(), self._episode_return.numpy(), self._episode_lost.numpy(),
                            self._frames.numpy(), self._episodes.numpy(), target.numpy())  # fmt: skip
        pool = ThreadPoolExecutor(num_groups - 1) if num_groups > 1 else None
        try:
            while not (stop is not None and stop()):
                before = counter.clone()
                frames_before = self._frames.numpy().copy()
                state = (env.arrays(), self.quantizer.map.arrays(), self.q.arrays(), self.exploration.arrays(), learner)
                trigger = self.trigger.arrays()

                def call(g: int) -> tuple:
                    first, last = groups[g]
                    return fused_loop.train_chunk(*state, shares[g], trigger, pending, progress,
                                                  Buffers(group_records[g], transitions), cuts, count_frames, robots,
                                                  steps, first, last)  # fmt: skip

                futures = [pool.submit(call, g) for g in range(1, num_groups)] if pool is not None else []
                results = [call(0)] + [f.result() for f in futures]
                failures = [r for r in results if r[3] >= fused_loop.FAILED_START]
                if failures:  # the first to fail in (step, group) order, named at its step
                    taken, _, _, reason, info = min(failures, key=lambda r: r[0])
                    self.learner.updates += taken
                    if reason == fused_loop.FAILED_START:
                        raise env._no_start_error(info)
                    if reason == fused_loop.FAILED_VALUE:  # counted as the pipeline counts it: update n of n
                        self.learner.updates += 1
                        self.learner.raise_non_finite(info, self.learner.updates)
                    raise RuntimeError(f"the fused loop ran out of trace capacity at robot {info}")  # pragma: no cover
                self.learner.updates += max(r[0] for r in results)
                self._append_records(self._merge_records(group_records, results, frames_before), records)
                if results[0][2]:
                    self._store(transitions[: results[0][2]])
                self.trigger.warn_full(refused)
                refused = self.trigger.refused.clone()
                if not bar.disable:
                    bar.update(int((torch.minimum(counter, target) - torch.minimum(before, target)).sum()))
                if all(r[3] == fused_loop.STOPPED_DONE for r in results):
                    break
        finally:
            if pool is not None:
                pool.shutdown()
        # The pending step as a TensorDict, as the step-by-step loop leaves it.
        batch = env.batch_size
        td = self.quantizer._call(env.current_observation(torch.from_numpy(pending.lost).reshape(batch)))
        td.set("action_value", torch.from_numpy(pending.values).reshape(*batch, -1).to(td.device))
        td.set("action", torch.from_numpy(pending.action).reshape(batch).to(td.device))
        td.set("ambiguous", torch.from_numpy(pending.ambiguous).reshape(batch).to(td.device))
        self._td = td

    def _thread_shares(self, shares: np.ndarray, count: int) -> list[np.ndarray]:
        """The learner's scratch (:func:`~torchrl_stereonav.core.tabular.qlambda_rows`'s
        ``shares``) for ``count`` more threads, kept between calls (its marks stay unique)."""
        kept = [a for a in self._shares if a.shape == shares.shape]
        while len(kept) < count:
            kept.append(np.zeros_like(shares))
        self._shares = kept
        return kept[:count]

    def _merge_records(self, buffers: list[np.ndarray], results: list[tuple], frames_before: np.ndarray) -> np.ndarray:
        """The groups' records in the order one kernel call writes them: by step, then row
        (a record's step is its run's frame count: ``B`` frames a step since the chunk began)."""
        parts = [buffer[: result[1]] for buffer, result in zip(buffers, results)]
        if len(parts) == 1:
            return parts[0]
        rows = np.concatenate(parts)
        run = rows[:, 0].astype(np.int64)
        step = (rows[:, 2].astype(np.int64) - frames_before[run]) // self.robots
        return rows[np.lexsort((run, step))]  # stable: a run's robots keep their row order

    def _append_records(self, rows: np.ndarray, records: list[TensorDict]) -> None:
        """Episode records of :func:`~torchrl_stereonav.core.loop.count_step`'s rows
        (:data:`~torchrl_stereonav.core.loop.RECORD_FIELDS`) as columns, logged."""
        if not rows.shape[0]:  # most steps of the step-by-step loop end no episode
            return
        fresh = records_from_rows(rows, self._seed_array)
        records.append(fresh)
        if self.logger is not None:
            log_records(self.logger, fresh, runs=self.runs is not None)

    def _store(self, rows: np.ndarray) -> None:
        """The fused loop's transitions (:data:`~torchrl_stereonav.core.loop.TRANSITION_FIELDS`) into the buffer."""
        data = torch.from_numpy(rows)
        column = {name: data[:, k] for k, name in enumerate(fused_loop.TRANSITION_FIELDS)}
        ints = lambda *names: torch.stack([column[n] for n in names], -1).long()  # noqa: E731
        flag = lambda name: column[name].bool().unsqueeze(-1)  # noqa: E731
        n = data.shape[0]
        stored = TensorDict({
            "physical_state": ints("x_left", "pseudo_disparity"), "state_index": column["state_index"].long(),
            "action": column["action"].long(), "ambiguous": column["ambiguous"].bool(),
            "next": {"physical_state": ints("next_x_left", "next_pseudo_disparity"),
                     "state_index": column["next_state_index"].long(),
                     "reward": column["reward"].float().unsqueeze(-1), "terminated": flag("terminated"),
                     "truncated": flag("truncated"), "done": flag("terminated") | flag("truncated"),
                     "lost": column["lost"].bool()},
        }, batch_size=[n])  # fmt: skip
        if self.runs is not None:
            stored.set("run", column["run"].long())
        self.replay_buffer.extend(stored)

    def _step(self, active: torch.Tensor | None, records: list[TensorDict]) -> None:
        """One step of every run (of the ``active`` runs: the others stand still)."""
        td = self._td
        mask = None if active is None else self._mask(active)
        if mask is not None:
            td.set("_step", mask)
        transition, td_next = self.env.step_and_maybe_reset(td)
        if mask is not None:
            td_next.set("_step", mask)  # runs that stand still draw no exploration numbers
        self.policy(td_next)
        if mask is not None:
            # Runs that stand still keep their pending action, the values it was chosen from
            # and their lost flag (their observation and cell are unchanged: no step, no
            # update, no split), so that standing still leaves a run's state as it was.
            for key in (*self.policy.out_keys, "lost"):
                if key in transition.keys():
                    new, old = td_next.get(key), transition.get(key)
                    keep = mask.reshape(*mask.shape, *([1] * (new.dim() - mask.dim())))
                    td_next.set(key, torch.where(keep, new, old))
            del td_next["_step"]
            transition.set("_step", mask)
        transition.set(("next", "action"), td_next.get("action"))
        if learn_step(self.learner, self.trigger, transition, mask)[1]:  # a split
            self.tabular_agent.relookup(td_next)  # the pending states' cells in the split map
        if self.replay_buffer is not None:
            stored = transition.exclude("_step")
            if self.runs is not None:  # so that StateIndexRelookup can look cells up in their run's map
                stored.set("run", self._run_ids)
            stored = stored.reshape(-1)
            self.replay_buffer.extend(stored if mask is None else stored[mask.reshape(-1)])
        self._td = td_next
        self._count(transition.get("next"), None if mask is None else mask.reshape(-1).cpu(), records)

    def _count(self, nxt: TensorDictBase, stepped: torch.Tensor | None, records: list[TensorDict]) -> None:
        """Episode bookkeeping of one step (:func:`~torchrl_stereonav.core.loop.count_step`, the
        fused loop's); appends a record per finished episode."""
        rows = self.base_env.batch_size.numel()
        flat = lambda key, dtype: as_array(nxt.get(key), dtype)  # noqa: E731
        active = np.ones(self.num_runs, dtype=np.bool_) if stepped is None else \
            stepped.view(self.num_runs, -1).any(-1).numpy()  # fmt: skip
        counters = self.trigger.counters.numpy()
        buffer = np.empty((rows, len(fused_loop.RECORD_FIELDS)))
        progress = Progress(self._episode_steps.numpy(), self._episode_return.numpy(), self._episode_lost.numpy(),
                            self._frames.numpy(), self._episodes.numpy(), self._episode_goal.numpy())  # fmt: skip
        written = fused_loop.count_step(
            self.robots, active, flat("reward", np.float64), flat("lost", np.bool_), flat("done", np.bool_),
            flat("terminated", np.bool_), self.quantizer.map.cells.numpy(), counters, progress, buffer, np.int64(0),
        )  # fmt: skip
        self._append_records(buffer[:written], records)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything needed to continue exactly: map, table, traces, streams, env, loop state."""
        if self._td is None:
            self._start()
        return {
            "format": _CHECKPOINT_FORMAT,
            "agent": dataclasses.asdict(self.agent),
            "env_config": config_to_dict(self.base_env.config),
            "batch_size": list(self.base_env.batch_size),
            "seeds": list(self.seeds),
            "transform": self.env.transform.state_dict(),
            "q": self.q.state_dict(),
            "learner": self.learner.state_dict(),
            "trigger": self.trigger.state_dict(),
            "exploration": {k: v.clone() for k, v in self.exploration.state_dict().items()},
            "env": self.base_env.sim_state(),
            "td": self._td.cpu().to_dict(),
            "counters": {
                "frames": self._frames.clone(),
                "episodes": self._episodes.clone(),
                "episode_goal": self._episode_goal.clone(),
            },
            "episode": {
                "steps": self._episode_steps.clone(),
                "return": self._episode_return.clone(),
                "lost": self._episode_lost.clone(),
            },
        }

    def run_state_dict(self, run: int) -> dict:
        """Run ``run``'s state alone: the :meth:`state_dict` of a trainer of that seed only.

        It loads into an ``OnlineTrainer(StereoNavEnv(config, batch_size=[1, B],
        seed=[seed]), agent)``, which then continues exactly as the run would have
        in the batch (tested). See :func:`select_run`.
        """
        return select_run(self.state_dict(), run)

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`, atomically: ``ValueError`` on a mismatched or
        corrupted checkpoint, and then nothing has changed.

        The checkpoint must come from the same agent settings, env config, batch
        size and seeds. Everything is validated before anything is applied: the
        state is first loaded into a fresh twin of this trainer, where every part
        checks its own entries (map partition, table dtype and finite values, trace
        indices and lengths, streams, env state inside the arena, loop windows,
        counters, the pending step's keys, shapes and cells).
        """
        self._check_header(state)
        twin = self._twin()
        reference = twin.policy(twin.env.reset())  # what a started trainer's pending step holds
        try:
            twin._apply(state, reference)
        except (KeyError, TypeError, IndexError, RuntimeError, AttributeError) as error:
            raise ValueError(f"corrupted or mismatched checkpoint: {error!r}") from None
        self._apply(state, None)

    def _check_header(self, state: dict) -> None:
        if not isinstance(state, dict) or state.get("format") != _CHECKPOINT_FORMAT:
            found = state.get("format") if isinstance(state, dict) else type(state).__name__
            older = isinstance(found, str) and found.startswith("torchrl_stereonav.trainer/")
            raise ValueError(f"not a {_CHECKPOINT_FORMAT} checkpoint (format={found!r})"
                             + ("; it was written by an older torchrl_stereonav, whose format this version "
                                "does not read" if older else ""))  # fmt: skip
        if not isinstance(state.get("agent"), dict):
            raise ValueError("corrupted checkpoint: 'agent' must be a dict of AgentConfig fields")
        # Fields added to AgentConfig after a checkpoint was written take their defaults.
        saved_agent = {**dataclasses.asdict(AgentConfig()), **state["agent"]}
        if saved_agent != dataclasses.asdict(self.agent):
            raise ValueError(f"checkpoint agent {state['agent']} differs from this trainer's {self.agent}")
        for key, mine in (("env_config", config_to_dict(self.base_env.config)),
                          ("batch_size", list(self.base_env.batch_size)), ("seeds", list(self.seeds))):  # fmt: skip
            if state.get(key) != mine:
                raise ValueError(f"checkpoint {key} {state.get(key)!r} differs from this trainer's {mine!r}")

    def _twin(self) -> OnlineTrainer:
        """A fresh trainer of the same env, agent, device and modules (no logger, no buffer)."""
        env = self.base_env
        twin_env = StereoNavEnv(env.config, batch_size=env.batch_size, seed=list(self.seeds), device=env.device)
        transform = None if self.observation_transform is None else self.observation_transform.clone()
        return OnlineTrainer(twin_env, self.agent, observation_transform=transform)

    def _apply(self, state: dict, reference: TensorDictBase | None) -> None:
        """Loads every part of ``state``; with a ``reference`` pending step, also checks the
        saved step and the counters against it (the twin's pass)."""
        if reference is not None:
            self._check_loop_state(state, reference)
        self.env.transform.load_state_dict(state["transform"])
        self.q.load_state_dict(state["q"])
        if reference is not None:
            robots = state["learner"].get("robots")
            if robots not in (0, self.base_env.batch_size.numel()):
                raise ValueError(f"corrupted or mismatched checkpoint: learner traces of {robots!r} robots, "
                                 f"this env has {self.base_env.batch_size.numel()}")  # fmt: skip
        self.learner.load_state_dict(state["learner"])
        self.trigger.load_state_dict(state["trigger"])
        exploration = state["exploration"]
        for name, mine in self.exploration.state_dict().items():
            check_tensor("exploration", name, exploration.get(name), dtype=mine.dtype, shape=list(mine.shape))
        if not torch.equal(exploration["keys"], self.exploration.keys):
            raise ValueError("corrupted or mismatched checkpoint: the exploration streams' keys are another seed's")
        self.exploration.load_state_dict(exploration)
        self.base_env.load_sim_state(state["env"])
        self._td = TensorDict(state["td"], batch_size=self.base_env.batch_size).to(self.base_env.device)
        if reference is not None:
            cells = self.quantizer.lookup(self._td.get("physical_state"))
            if not torch.equal(cells, self._td.get("state_index")):
                raise ValueError("corrupted or mismatched checkpoint: the pending step's 'state_index' "
                                 "does not match its 'physical_state' in the saved map")  # fmt: skip
        counters, episode = state["counters"], state["episode"]
        self._frames, self._episodes = counters["frames"].clone(), counters["episodes"].clone()
        self._episode_goal = counters["episode_goal"].clone()
        self._episode_steps = episode["steps"].clone()
        self._episode_return = episode["return"].clone()
        self._episode_lost = episode["lost"].clone()

    def _check_loop_state(self, state: dict, reference: TensorDictBase) -> None:
        """The saved pending step and counters: the reference step's keys, dtypes and shapes,
        actions in range, counters >= 0 of one entry per run and per robot."""
        saved = state.get("td")
        if not isinstance(saved, dict):
            raise ValueError("corrupted checkpoint: 'td' must be a dict of tensors")
        flat = TensorDict(saved, batch_size=[]).flatten_keys(".") if saved else TensorDict()
        mine = {".".join(k) if isinstance(k, tuple) else k: v for k, v in reference.items(True, True)}
        if set(flat.keys()) != set(mine):
            raise ValueError(f"corrupted or mismatched checkpoint: the pending step has keys {sorted(flat.keys())}, "
                             f"expected {sorted(mine)}")  # fmt: skip
        for key, value in mine.items():
            check_tensor("pending step", key, flat.get(key), dtype=value.dtype, shape=list(value.shape))
        check_tensor("pending step", "action", flat.get("action"), dtype=torch.int64, low=0,
                     high=self.base_env.config.num_actions - 1)  # fmt: skip
        runs, rows = self.num_runs, self.base_env.batch_size.numel()
        counters, episode = state.get("counters"), state.get("episode")
        if not isinstance(counters, dict) or not isinstance(episode, dict):
            raise ValueError("corrupted checkpoint: 'counters' and 'episode' must be dicts")
        for name in ("frames", "episodes", "episode_goal"):
            check_tensor("counters", name, counters.get(name), dtype=torch.int64, shape=[runs], low=0)
        check_tensor("episode", "steps", episode.get("steps"), dtype=torch.int64, shape=[rows], low=0)
        check_tensor("episode", "return", episode.get("return"), dtype=torch.float64, shape=[rows], finite=True)
        check_tensor("episode", "lost", episode.get("lost"), dtype=torch.int64, shape=[rows], low=0)
