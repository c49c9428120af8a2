"""What recipes and benchmarks share: a batch of seeded runs from one config, and its figures.

:func:`build_trainer` turns an :class:`~torchrl_stereonav.config.ExperimentConfig`
into one :class:`~torchrl_stereonav.training.OnlineTrainer` whose runs are the
config's seeds (an env of batch ``[R, B]``); :func:`test_runs` gives every run's
greedy tests and :func:`run_results` one JSON-ready row per seed, which
:func:`~torchrl_stereonav.stats.summarize` turns into means with 95% intervals.
"""

from __future__ import annotations

import io
import itertools
import multiprocessing
import multiprocessing.connection
import sys
from typing import Any, Callable, Iterator

from tqdm import tqdm

import torch

from torchrl_stereonav.config import ExperimentConfig, check_int
from torchrl_stereonav.envs.stereo_nav import StereoNavEnv
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.cli import Interrupt, RunDirectory
from torchrl_stereonav.training import (
    OnlineTrainer, _trainer_from_state, concat_runs, evaluate, evaluation_starts, log_records, select_run,
)  # fmt: skip

__all__ = ["SUMMARY_KEYS", "build_trainer", "resumed_stage", "run_results", "test_runs", "test_starts", "train_episodes"]

SUMMARY_KEYS = (
    "eval_success_rate", "eval_mean_steps", "steps_ratio_to_oracle", "spl", "new_cells",
    "split_events", "train_frames", "train_success_rate_last_50",
)  # fmt: skip
"""The per-run figures a recipe's ``summary`` reports (mean and 95% interval over seeds)."""


def build_trainer(config: ExperimentConfig, *, robots: int = 1, device: Any = None, **kwargs) -> OnlineTrainer:
    """One trainer for all of ``config.seeds``: R runs of ``robots`` robots each.

    ``kwargs`` go to :class:`~torchrl_stereonav.training.OnlineTrainer` (logger, replay buffer, ...).
    """
    env = StereoNavEnv(config.env, batch_size=[len(config.seeds), robots], seed=list(config.seeds), device=device)
    return OnlineTrainer(env, config.agent, **kwargs)


def test_starts(config: ExperimentConfig, starts: int | None = None, seed: int | None = None):
    """``(starts, oracle_steps)``: the fixed test starts of ``config.eval`` and the oracle's steps."""
    n = starts if starts is not None else config.eval.starts
    s = seed if seed is not None else config.eval.seed
    test_config = config.env if config.eval.max_steps is None else config.env.replace(
        max_episode_steps=config.eval.max_steps)  # fmt: skip
    given = evaluation_starts(test_config, n, s)
    return given, plan(test_config, given["start_pose"], given["target_position"]).steps


def test_runs(trainer: OnlineTrainer, config: ExperimentConfig, starts, oracle_steps: torch.Tensor,
              **kwargs) -> list[dict]:  # fmt: skip
    """Every run's greedy tests on ``starts`` in the task ``config.env`` (a list, one dict per run)."""
    results = evaluate(config.env, trainer.quantizer, trainer.q, starts, max_steps=config.eval.max_steps,
                       oracle_steps=oracle_steps, ties=config.eval.ties, **kwargs)  # fmt: skip
    return results if isinstance(results, list) else [results]


def run_results(trainer: OnlineTrainer, records: list[dict], tests: list[dict]) -> list[dict]:
    """One row per run: its seed, map growth, triggers, training and test figures."""
    cells = trainer.quantizer.map
    trigger = trainer.trigger
    frames = trainer.run_frames
    rows = []
    for run, seed in enumerate(trainer.seeds):
        mine = [r for r in records if r["run"] == run]
        last = mine[-50:]
        test = tests[run]
        rows.append({
            "seed": seed,
            "initial_cells": cells.initial_cells,
            "final_cells": cells.run_cells(run),
            "new_cells": cells.run_cells(run) - cells.initial_cells,
            "split_events": int(trigger.splits[run]) if trigger is not None else 0,
            "ambiguous_triggers": int(trigger.ambiguous_triggers[run]) if trigger is not None else 0,
            "loop_triggers": int(trigger.loop_triggers[run]) if trigger is not None else 0,
            "mixed_triggers": int(trigger.mixed_triggers[run]) if trigger is not None else 0,
            "refused_splits": int(trigger.refused[run]) if trigger is not None else 0,
            "train_episodes": len(mine),
            "train_frames": frames[run],
            "train_success_rate_last_50": sum(r["caught"] for r in last) / max(1, len(last)),
            "eval_mean_steps": test["mean_steps"],
            "eval_success_rate": test["success_rate"],
            "eval_mean_steps_success": test["mean_steps_success"],
            "oracle_mean_steps": test["oracle_mean_steps"],
            "steps_ratio_to_oracle": test["steps_ratio_to_oracle"],
            "spl": test["spl"],
            "eval_lost_loops": test["failures"]["lost_loop"],
            "eval_turn_loops": test["failures"]["turn_loop"],
        })  # fmt: skip
    return rows


def resumed_stage(run: RunDirectory, stage: str) -> dict | None:
    """The checkpoint of ``run`` if it was resumed in ``stage`` (see :func:`train_episodes`), else None."""
    state = run.state
    return state if state is not None and state.get("stage") == stage else None


def train_episodes(trainer: OnlineTrainer, episodes: int, run: RunDirectory, records: list[dict], *,
                   stage: str = "train", every: int = 50, progress: bool = False,
                   extra: Callable[[], dict] | None = None, workers: int = 1) -> list[dict]:  # fmt: skip
    """Trains every run of ``trainer`` to ``episodes`` episodes in all, checkpointed and resumable.

    Sets every run's goal to ``episodes`` at once and appends the episode records to
    ``records``. The runs never wait for each other: a checkpoint is taken at the
    step boundary where the slowest run reaches the next multiple of ``every``
    episodes, while the faster runs are wherever they are (a run's results depend
    only on its seed, so this equals chunks that each end at the same episode for
    every run, without the steps in which a chunk's early finishers stand still:
    28% of the paper preset's steps on seeds 0-63). After each such stop, and when Ctrl-C asks to stop
    (:class:`~torchrl_stereonav.cli.Interrupt`: the trainer stops at a step boundary),
    it saves ``{"stage", "trainer", "records", "extra"}`` to the run directory
    (``extra()``: the recipe's own data of this stage, e.g. its test points). After a
    Ctrl-C it marks the run interrupted and raises ``KeyboardInterrupt``.

    ``workers > 1`` trains the runs in that many processes, each a contiguous group of
    the runs (one CPU thread each) that trains on without waiting for the others; a
    checkpoint joins each group's last report. The records, the learnt state and the logs
    equal those of ``workers=1`` (tested); it needs :attr:`OnlineTrainer.can_subset`
    and at most one worker per run. On a machine with several cores this uses them:
    one process steps its batch on one core, as the tensors of a few dozen runs
    are too small for torch's threads.

    If the run directory was resumed in ``stage`` (:func:`resumed_stage`), the first
    call loads the checkpoint: the trainer's state, ``records`` (replayed to the
    trainer's logger); the recipe restores its ``extra`` itself. Records, logs and
    the learnt state then equal an uninterrupted run's (tested), whatever
    ``workers`` the interrupted and the resumed run used.

    Returns:
        ``records``.
    """
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an int >= 1, got {every!r}")
    _check_workers(workers, trainer)
    saved = resumed_stage(run, stage)
    if saved is not None:
        trainer.load_state_dict(saved["trainer"])
        records[:] = saved["records"]
        if trainer.logger is not None:
            log_records(trainer.logger, records, runs=trainer.runs is not None)
        run.state = None  # consumed: later calls and stages go on from the trainer

    batch = _Shrinking(trainer)
    alone = workers == 1 or batch.done(episodes)  # (nothing to train: no processes)
    with Interrupt() as interrupt, (batch if alone else _Workers(trainer, workers)) as batch:
        bar = tqdm(total=episodes, initial=min(batch.slowest, episodes), disable=not progress,
                   desc=f"{stage}: episodes")  # fmt: skip
        for new in batch.checkpoints(episodes, every, interrupt):
            if not alone and trainer.logger is not None:  # the workers' trainers have no logger
                log_records(trainer.logger, new, runs=True)
            records.extend(new)
            bar.update(min(batch.slowest, episodes) - bar.n)
            records.sort(key=lambda r: (r["run"], r["episode"]))  # one order, however the runs were batched
            state = batch.joined()
            run.save({"stage": stage, "trainer": state, "records": records,
                      "extra": extra() if extra is not None else {}})  # fmt: skip
            if interrupt():
                run.interrupted()
                bar.close()
                batch.take(state)
                raise KeyboardInterrupt(f"interrupted: the run is saved in {run.path}; continue it with --resume")
        bar.close()
        batch.take()
    return records


def _check_workers(workers: int, trainer: OnlineTrainer) -> None:
    """Refuses a ``workers`` count that :func:`train_episodes` cannot use for ``trainer``."""
    check_int("workers", workers, 1)
    if workers > 1 and not trainer.can_subset:
        raise ValueError("workers > 1 needs a trainer of runs (batch [R, B]) of a table, without a replay "
                         "buffer or an observation transform")  # fmt: skip
    if workers > trainer.num_runs:
        raise ValueError(f"workers must be at most the number of runs ({trainer.num_runs}), got {workers}")


class _Shrinking:
    """The runs of ``trainer`` trained towards their goal in one batch that shrinks.

    Runs that reached the goal stand still, yet cost their share of every batch step.
    When half of the batch stands still, the runs still learning go on in a trainer of
    their own (:meth:`OnlineTrainer.subset`: each run goes on exactly as in the batch)
    and the others are kept as they are (their final states); :meth:`joined` joins
    them again (:func:`concat_runs`), and :meth:`take` leaves ``trainer`` as if it had
    trained all the way.
    """

    def __init__(self, trainer: OnlineTrainer) -> None:
        self.trainer, self.current, self.finished = trainer, trainer, {}
        self.ids = list(range(trainer.num_runs))  # original run of each run of ``current``

    def __enter__(self) -> _Shrinking:
        return self

    def __exit__(self, *exc) -> None:
        pass

    @property
    def slowest(self) -> int:
        return min(self.current.run_episodes)

    @property
    def goal(self) -> int:
        return min(_per_run(self.current.episode_goal))  # all runs share their episode goals

    def done(self, episodes: int) -> bool:
        return self.slowest >= self.goal >= episodes

    def checkpoints(self, episodes: int, every: int, stopped: Callable[[], bool]) -> Iterator[list[dict]]:
        """Trains every run to ``episodes`` episodes; yields the new records at each
        checkpoint: where the slowest run reaches a multiple of ``every``, and where
        ``stopped()`` stopped the runs (the caller then stops asking for more)."""
        while not self.done(episodes):
            yield self.advance(episodes, min(episodes, (self.slowest // every + 1) * every), stopped)

    def advance(self, episodes: int, mark: int, stopped: Callable[[], bool]) -> list[dict]:
        """Trains until the slowest run has ``mark`` episodes (goal: ``episodes``) or
        ``stopped()``; returns the new records, ``run`` the trainer's run index."""
        records = []
        while self.slowest < mark:
            current = self.current
            shrink = len(self.ids) // 2 if current.can_subset else -1

            def stop() -> bool:
                return stopped() or min(current.run_episodes) >= mark or current.runs_learning <= shrink

            new = current.run(episodes=max(0, episodes - self.goal), stop=stop)
            for record in new:
                record["run"] = self.ids[record["run"]]
            records.extend(new)
            if stopped() or current.runs_learning > shrink:
                break
            if self.slowest < mark:
                state = current.state_dict()
                done = _per_run(current.episode_goal)
                keep = [i for i, e in enumerate(current.run_episodes) if e < done[i]]
                self.finished.update({self.ids[i]: select_run(state, i) for i in range(len(self.ids)) if i not in keep})
                self.current, self.ids = current.subset(keep, state), [self.ids[i] for i in keep]
        return records

    def joined(self) -> dict:
        """The state of all the runs, as a trainer of ``trainer``'s runs."""
        if self.current is self.trainer:
            return self.trainer.state_dict()
        state = self.current.state_dict()
        parts = {**self.finished, **{r: select_run(state, i) for i, r in enumerate(self.ids)}}
        return concat_runs([parts[r] for r in range(self.trainer.num_runs)])

    def take(self, state: dict | None = None) -> None:
        """Loads the joined state (``state`` if the caller has it) into ``trainer``."""
        if self.current is not self.trainer:
            self.trainer.load_state_dict(self.joined() if state is None else state)


def _dumps(payload: Any) -> bytes:
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def _loads(data: bytes) -> Any:
    return torch.load(io.BytesIO(data), weights_only=True)


class _Workers:
    """The runs of ``trainer`` in ``workers`` processes, each a :class:`_Shrinking` batch of
    a contiguous group of them; the same interface as :class:`_Shrinking`.

    On Linux the processes are forked, as a ``DataLoader``'s workers are, and set one
    torch thread before any tensor op (a spawned process pays about 3 s to import
    torch and TorchRL; elsewhere they are spawned). They ignore SIGINT: Ctrl-C reaches
    the parent, whose :class:`~torchrl_stereonav.cli.Interrupt` then asks every worker
    to stop at its next step boundary. States travel as ``torch.save`` bytes and load
    with ``weights_only=True``.
    """

    def __init__(self, trainer: OnlineTrainer, workers: int) -> None:
        self.trainer = trainer
        runs = trainer.num_runs
        bounds = [runs * w // workers for w in range(workers + 1)]
        self.groups = [list(range(bounds[w], bounds[w + 1])) for w in range(workers)]
        self.context = multiprocessing.get_context("fork" if sys.platform == "linux" else "spawn")
        self.stop_event = self.context.Event()
        self.processes, self.connections = [], []
        self.slowests, self.goals, self.states = [], [], []

    def __enter__(self) -> _Workers:
        import signal

        state = self.trainer.state_dict()
        env = self.trainer.base_env
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the workers
        try:
            for group in self.groups:
                parent, child = self.context.Pipe()
                process = self.context.Process(target=_worker, daemon=True,
                                               args=(child, str(env.device), self.stop_event))  # fmt: skip
                process.start()
                child.close()
                # Until it reports, a worker's part of a checkpoint is the state it started from.
                self.states.append(_dumps(concat_runs([select_run(state, r) for r in group])))
                parent.send_bytes(self.states[-1])
                self.processes.append(process)
                self.connections.append(parent)
        finally:
            signal.signal(signal.SIGINT, previous)
        for connection in self.connections:
            slowest, goal = self._receive(connection)
            self.slowests.append(slowest)
            self.goals.append(goal)
        return self

    def __exit__(self, kind, *exc) -> None:
        if kind is not None:  # an error or a hard Ctrl-C here: what the workers hold is lost anyway
            for process in self.processes:
                process.terminate()
        for connection in self.connections:
            try:
                connection.send(("close",))
            except OSError:
                pass
        for process in self.processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
                process.join()
        for connection in self.connections:
            connection.close()

    def _receive(self, connection) -> tuple:
        try:
            message = connection.recv()
        except EOFError:
            raise RuntimeError("a training worker died without a word (killed, or out of memory?)") from None
        if message[0] == "error":
            raise RuntimeError(f"a training worker failed:\n{message[1]}")
        return message[1:]

    @property
    def slowest(self) -> int:
        return min(self.slowests)

    @property
    def goal(self) -> int:
        return min(self.goals)

    def checkpoints(self, episodes: int, every: int, stopped: Callable[[], bool]) -> Iterator[list[dict]]:
        """As :meth:`_Shrinking.checkpoints`. Every worker trains its group on without
        waiting for the others and reports at its own checkpoints; a checkpoint of all
        the runs is where the slowest run reaches a multiple of ``every``, made of each
        worker's last report (each one consistent: its records and its runs' state)."""
        for connection in self.connections:
            connection.send(("train", episodes, every))
        final = [False] * len(self.connections)
        mark = min(episodes, (self.slowest // every + 1) * every)
        new = []
        while not all(final):
            for connection in multiprocessing.connection.wait(self.connections, timeout=0.05):
                w = self.connections.index(connection)
                records, self.slowests[w], self.goals[w], final[w] = self._receive(connection)
                self.states[w] = connection.recv_bytes()
                group = self.groups[w]
                for record in records:
                    record["run"] = group[record["run"]]
                new.extend(records)
            if stopped():
                self.stop_event.set()  # each worker stops at its next step boundary and reports
            elif self.slowest >= mark and not all(final):
                yield new
                new, mark = [], min(episodes, (self.slowest // every + 1) * every)
        yield new

    def joined(self) -> dict:
        return concat_runs([_loads(data) for data in self.states])

    def take(self, state: dict | None = None) -> None:
        self.trainer.load_state_dict(self.joined() if state is None else state)


def _worker(connection, device: str, stop_event) -> None:
    """A :class:`_Workers` process: the trainer of the state it is sent, advancing when asked."""
    import signal
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    try:
        batch = _Shrinking(_trainer_from_state(_loads(connection.recv_bytes()), device=device))
        connection.send(("ready", batch.slowest, batch.goal))
        while True:
            message = connection.recv()
            if message[0] == "close":
                break
            _, episodes, every = message
            final = batch.done(episodes)
            checkpoints = batch.checkpoints(episodes, every, stop_event.is_set)
            for new in itertools.chain(checkpoints, [[]] if final else []):
                final = batch.done(episodes) or stop_event.is_set()
                connection.send(("report", new, batch.slowest, batch.goal, final))
                connection.send_bytes(_dumps(batch.joined()))
                if final:
                    break
    except EOFError:  # the parent is gone
        pass
    except BaseException:
        connection.send(("error", traceback.format_exc()))
    finally:
        connection.close()


def _per_run(value) -> list[int]:
    return value if isinstance(value, list) else [value]
