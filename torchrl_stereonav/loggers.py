"""TorchRL's ``CSVLogger`` with its scalar rows written in batches: what ``--logger csv`` opens.

TorchRL's ``CSVExperiment.add_scalar`` checks the file exists, writes one row and flushes
it, for every scalar. A recipe logs five per episode and seed (the Figure 6 recipe
128,000), and those calls took 2.4 s of its 8 s on a 2-core CPU (cProfile). Here the rows
wait in memory and are written together: at :meth:`flush` (TorchRL's ``Logger.flush``,
which the recipes' run directory calls at every checkpoint, interrupt and completion), at
least once a second while scalars keep coming, and when the process ends. The in-memory
copy of every point (``experiment.scalars``, which TorchRL keeps for the logger's
``state_dict``) is two arrays a name, 16 bytes a point instead of about 120 as a list of
tuples (64 seeds x 16,000 episodes log 5.1M points). The files, their rows and the
``state_dict`` are exactly ``CSVLogger``'s; only when the rows reach the disk changes.
"""

from __future__ import annotations

import os
import time
import weakref
from array import array
from collections import defaultdict
from collections.abc import Iterable

from torchrl.record.loggers.csv import CSVExperiment, CSVLogger

__all__ = ["BufferedCSVLogger"]

_FLUSH_SECONDS = 1.0


class _Points:
    """One scalar's ``(step, value)`` points in two arrays, read as ``CSVExperiment``'s list
    of tuples (``len``, iteration, indexing, ``list(points)``). Integer steps are int64;
    the first step that is not an int turns the steps into a plain list."""

    __slots__ = ("steps", "values")

    def __init__(self) -> None:
        self.steps: array | list = array("q")
        self.values = array("d")

    def append(self, point: tuple) -> None:
        self.extend((point,))

    def extend(self, points: Iterable[tuple]) -> None:
        points = list(points)
        steps = [step for step, _ in points]
        if isinstance(self.steps, array):
            try:
                steps = array("q", steps)
            except (TypeError, OverflowError):  # a float (or huge) step: keep every step as given
                self.steps = self.steps.tolist()
        self.steps.extend(steps)
        self.values.extend(value for _, value in points)

    def __len__(self) -> int:
        return len(self.values)

    def __iter__(self):
        return zip(self.steps, self.values)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return list(zip(self.steps[index], self.values[index]))
        return self.steps[index], self.values[index]

    def __eq__(self, other) -> bool:
        return list(self) == list(other)

    def __repr__(self) -> str:
        return f"_Points({list(self)!r})"


class _BufferedExperiment(CSVExperiment):
    """A ``CSVExperiment`` whose scalar rows are written at :meth:`flush` (and once a second)."""

    def __init__(self, log_dir: str, **kwargs) -> None:
        super().__init__(log_dir, **kwargs)
        self.scalars = defaultdict(_Points)
        self._pending: dict[str, list[str]] = defaultdict(list)
        self._flushed = time.monotonic()
        weakref.finalize(self, _write_rows, self._pending, self.files, self.log_dir)  # at exit, too

    def add_scalar(self, name: str, value: float, global_step: int | None = None) -> None:
        if global_step is None:
            global_step = len(self.scalars[name])
        value = float(value)
        self.scalars[name].append((global_step, value))
        self._pending[name].append(",".join([str(global_step), str(value)]) + "\n")  # CSVExperiment's row
        if time.monotonic() - self._flushed >= _FLUSH_SECONDS:
            self.flush()

    def add_scalars(self, name: str, steps: list[int], values: list[float]) -> None:
        """``add_scalar`` of each ``(step, value)`` in order, at once."""
        values = [float(v) for v in values]
        self.scalars[name].extend(zip(steps, values))
        self._pending[name].extend(f"{step},{value}\n" for step, value in zip(steps, values))
        if time.monotonic() - self._flushed >= _FLUSH_SECONDS:
            self.flush()

    def flush(self) -> None:
        """Writes (and flushes) every row logged so far."""
        _write_rows(self._pending, self.files, self.log_dir)
        self._flushed = time.monotonic()


def _write_rows(pending: dict[str, list[str]], files: dict, log_dir: str) -> None:
    for name, rows in pending.items():
        if not rows:
            continue
        path = os.path.join(log_dir, "scalars", name + ".csv")
        handle = files.get(path)
        if handle is None or handle.closed:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            handle = files[path] = open(path, "a+")
        handle.write("".join(rows))  # one write: writelines pays the codec per row
        handle.flush()
        rows.clear()


class BufferedCSVLogger(CSVLogger):
    """``torchrl.record.loggers.CSVLogger`` (the same arguments, files and state) whose scalar
    rows are written by :meth:`flush` (``Logger.flush``), at least once a second while
    scalars are logged, and at exit, instead of one write and flush per scalar.

    Examples:
        >>> import tempfile
        >>> folder = tempfile.mkdtemp()
        >>> logger = BufferedCSVLogger("demo", log_dir=folder)
        >>> logger.log_scalar("train/return", 1000, step=7)
        >>> path = os.path.join(folder, "demo", "scalars", "train", "return.csv")
        >>> os.path.exists(path)
        False
        >>> logger.flush(); open(path).read()
        '7,1000.0\\n'
    """

    def log_scalars(self, name: str, steps: list[int], values: list[float]) -> None:
        """``log_scalar(name, value, step)`` for each pair, in order, in one call (what
        :func:`~torchrl_stereonav.training.log_records` uses for a chunk's episodes)."""
        self.experiment.add_scalars(name, steps, values)

    def _create_experiment(self) -> CSVExperiment:
        log_dir = str(os.path.join(self.log_dir, self.exp_name))
        return _BufferedExperiment(log_dir, video_format=self.video_format, video_fps=self.video_fps)

    def _checkpoint_state(self) -> dict:
        """``CSVLogger``'s: each name's points as a list of ``(step, value)`` tuples."""
        state = super()._checkpoint_state()
        state["scalars"] = {name: list(points) for name, points in state["scalars"].items()}
        return state

    def _load_checkpoint_state(self, state_dict) -> None:
        super()._load_checkpoint_state(state_dict)
        scalars = self.experiment.scalars
        for name, points in list(scalars.items()):  # back into arrays
            kept = scalars[name] = _Points()
            kept.extend(points)
