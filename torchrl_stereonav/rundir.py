"""A recipe's run folder and its Ctrl-C: library code that the CLI (:mod:`torchrl_stereonav.cli`)
and :mod:`torchrl_stereonav.experiment` share.

:class:`RunDirectory` keeps one run's results in one folder (a non-empty folder is refused
unless overwritten or resumed, checkpoints are written atomically); :class:`Interrupt`
turns Ctrl-C into a stop at the next learning step; :class:`exit_on_interrupt` is a recipe's
``__main__`` guard (exit status 130 on Ctrl-C, 1 on a full disk).
"""

from __future__ import annotations

import gc
import json
from pathlib import Path
from typing import Any, Callable

from torchrl_stereonav._io import DiskFullError, config_to_dict, save_atomic, write_json

__all__ = ["CHECKPOINT", "STATUS", "Interrupt", "RunDirectory", "exit_on_interrupt", "run_main"]


# Options that change how a run is carried out, not what it computes.
_RUN_ONLY = ("overwrite", "resume", "progress", "logger", "checkpoint_seconds")
STATUS = "status.json"
CHECKPOINT = "resume.pt"


class RunDirectory:
    """A recipe's output folder: one run's results, never mixed with another's.

    A fresh folder gets ``config.json`` and ``status.json`` (``complete: false``
    until :meth:`complete`). A folder that is not empty is refused unless
    ``overwrite`` (it is emptied) or ``resume`` (it must hold an incomplete run of
    the same config; :attr:`state` is then its last checkpoint, or None if it had
    none yet, and the folder is emptied; with ``keep_on_resume`` it is kept as it is).
    ``before_write(run)`` is called once the folder may be used and before anything is
    written to it (:func:`start_run` opens the logger there). Checkpoints (:meth:`save`) are written atomically to ``resume.pt``
    and read back with ``torch.load(weights_only=True)``.

    Raises:
        SystemExit: with the reason, when the folder cannot be used as asked.

    Examples:
        >>> import tempfile
        >>> from torchrl_stereonav.cli import RunOptions
        >>> out = Path(tempfile.mkdtemp()) / "run"
        >>> run = RunDirectory(RunOptions(out=out))
        >>> sorted(p.name for p in out.iterdir())
        ['config.json', 'status.json']
        >>> RunDirectory(RunOptions(out=out))
        Traceback (most recent call last):
        ...
        SystemExit: error: --out ... is not empty: pass --overwrite to replace it, or --resume to continue an interrupted run there
        >>> run.complete(); json.loads((out / "status.json").read_text())
        {'complete': True, 'interrupted': False}
    """

    def __init__(self, config: Any, *, resumable: bool = True, keep_on_resume: bool = False,
                 before_write: Any = None) -> None:  # fmt: skip
        self.path = Path(config.out)
        self.config = config_to_dict(config)
        self.state: dict | None = None
        self.resumed = False
        self.logger: Any = None  # the recipe's logger (start_run's): flushed by save, interrupted and complete
        # The folder is the same one by construction, however --out was spelt.
        wanted = {k: v for k, v in self.config.items() if k not in (*_RUN_ONLY, "out")}
        busy = self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir()))
        if self.path.exists() and not self.path.is_dir():
            raise SystemExit(f"error: --out {self.path} is a file, not a directory")
        if config.resume and config.overwrite:
            raise SystemExit("error: give --resume or --overwrite, not both")
        if config.resume:
            if not busy:
                raise SystemExit(f"error: --resume: {self.path} holds no run to resume")
            saved = self._read("config.json")
            status = self._read(STATUS)
            if saved is None or status is None:
                raise SystemExit(f"error: --resume: {self.path} holds no recipe run (no config.json or {STATUS})")
            if status.get("complete"):
                raise SystemExit(f"error: --resume: the run in {self.path} is complete; --overwrite to redo it")
            if {k: v for k, v in saved.items() if k not in (*_RUN_ONLY, "out")} != wanted:
                raise SystemExit(f"error: --resume: the run in {self.path} has another config; resume it with "
                                 "the same options (see its config.json)")  # fmt: skip
            checkpoint = self.path / CHECKPOINT
            if keep_on_resume:  # the folder itself is the state (a sweep's finished cells)
                self.resumed = True
            elif resumable and checkpoint.exists():
                import torch

                try:
                    self.state = torch.load(checkpoint, weights_only=True, map_location="cpu")
                except Exception as error:  # noqa: BLE001 - junk bytes raise many kinds
                    raise SystemExit(f"error: --resume: cannot read {checkpoint} ({error})") from None
                self.resumed = True
            else:  # nothing saved yet (or a recipe that restarts): start over in place
                self._empty()
        elif busy:
            if not config.overwrite:
                raise SystemExit(
                    f"error: --out {self.path} is not empty: pass --overwrite to replace it, or --resume to "
                    "continue an interrupted run there"
                )
            self._empty()
        if before_write is not None:  # what must work before the run writes anything (its logger)
            before_write(self)
        self.path.mkdir(parents=True, exist_ok=True)
        write_json(self.path / "config.json", self.config)
        self._status(complete=False)

    def _read(self, name: str) -> dict | None:
        try:
            value = json.loads((self.path / name).read_text())
        except (OSError, ValueError):
            return None
        return value if isinstance(value, dict) else None

    def _empty(self) -> None:
        import shutil

        for child in self.path.iterdir():
            shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()

    def _flush_logger(self) -> None:
        if self.logger is not None:
            self.logger.flush()  # TorchRL's Logger.flush

    def _status(self, **fields) -> None:
        write_json(self.path / STATUS, {**(self._read(STATUS) or {}), **fields})

    def save(self, state: dict) -> None:
        """Writes the recipe's checkpoint atomically (:func:`save_atomic`), after the logs so far."""
        self._flush_logger()
        save_atomic(state, self.path / CHECKPOINT)

    def interrupted(self) -> None:
        """Marks the run interrupted (``--resume`` continues it), after the logs so far."""
        self._flush_logger()
        self._status(complete=False, interrupted=True)

    def complete(self) -> None:
        """Marks the run complete, after the logs, and drops its resume checkpoint."""
        self._flush_logger()
        (self.path / CHECKPOINT).unlink(missing_ok=True)
        self._status(complete=True, interrupted=False)


class Interrupt:
    """Ctrl-C as a flag while training: the first SIGINT asks the loop to stop at the next
    step (then checkpoint), a second one interrupts at once. Use as a context manager;
    ``interrupt()`` says whether a stop was asked."""

    def __init__(self) -> None:
        self.asked = False
        self._previous = None

    def __call__(self) -> bool:
        return self.asked

    def __enter__(self) -> Interrupt:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.getsignal(signal.SIGINT)

            def ask(signum, frame):
                self.asked = True
                signal.signal(signal.SIGINT, self._previous)  # a second Ctrl-C is a hard stop

            signal.signal(signal.SIGINT, ask)
        return self

    def __exit__(self, *exc) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


class exit_on_interrupt:  # noqa: N801 - used like contextlib's lower-case managers
    """A recipe's ``__main__`` guard: a ``KeyboardInterrupt`` ends the process with its
    message and exit status 130 (the shell's for SIGINT) instead of a traceback, and a
    full disk with one line (:class:`~torchrl_stereonav._io.DiskFullError`: the file and
    the bytes being written; any other ``ENOSPC``: its message) and exit status 1."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind, error, traceback) -> bool:
        import errno
        import sys

        if kind is KeyboardInterrupt:
            sys.stderr.write(f"{error or 'interrupted'}\n")
            raise SystemExit(130) from None
        if isinstance(error, OSError) and error.errno == errno.ENOSPC:
            sys.stderr.write(f"error: {error if isinstance(error, DiskFullError) else f'the disk is full: {error}'}\n")
            raise SystemExit(1) from None
        return False


def run_main(main: Callable[[], Any]) -> None:
    """A recipe's ``if __name__ == "__main__":`` body: ``main()`` under
    :class:`exit_on_interrupt`, then ``gc.freeze()``. The process ends next, and its
    exit then skips the cyclic collections over the millions of objects torch,
    tensordict and torchrl made at import (about 1.3 s of a recipe's process time on
    a 2-core CPU, measured). Not for code that goes on running (a sweep's in-process
    cells call ``main`` under :class:`exit_on_interrupt` alone)."""
    try:
        with exit_on_interrupt():
            main()
    finally:
        gc.freeze()
