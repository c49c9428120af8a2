"""Command-line options for recipe configs: every field, nested ones as dotted names.

A recipe's config is a dataclass whose fields may themselves be config
dataclasses (``env: StereoNavConfig``, ``agent: AgentConfig``, ``eval:
EvalConfig``). Every leaf field becomes an option: ``--episodes 20``,
``--agent.lam 0``, ``--env.max_episode_steps 100`` (dashes also accepted:
``--agent.alpha-visits 10``). Booleans take ``--progress``, ``--no-progress``,
``--env.no-column-features`` or ``--agent.split false``. Integer tuples accept
ranges: ``--seeds 0-31``, ``--seeds 0 3 5-7``. Library code never prints; recipes print the resolved
config themselves.

:func:`start_run` also takes the run's output folder (:class:`RunDirectory`): a
non-empty ``--out`` is refused unless ``--overwrite`` or ``--resume``, and
nothing is written before every option has been validated. :class:`Interrupt`
turns Ctrl-C into a stop at the next learning step (then a checkpoint), and
:class:`exit_on_interrupt` ends a recipe with status 130 and its message.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any, Sequence, TypeVar

from torchrl_stereonav._io import DiskFullError, config_to_dict, save_atomic, write_json  # noqa: F401  (re-exported)

__all__ = ["Interrupt", "RunDirectory", "RunOptions", "TrainOptions", "config_to_dict", "exit_on_interrupt", "save_atomic", "parse_config", "parse_seeds", "start_run",
           "write_json"]

T = TypeVar("T")


def parse_seeds(tokens: Sequence[str] | str) -> tuple[int, ...]:
    """Integers from tokens that are ints or inclusive ranges ``a-b`` (also comma-separated).

    Examples:
        >>> parse_seeds(["0-3", "7"])
        (0, 1, 2, 3, 7)
        >>> parse_seeds("5,9")
        (5, 9)
    """
    if isinstance(tokens, str):
        tokens = [tokens]
    values: list[int] = []
    for token in (part for item in tokens for part in str(item).split(",") if part):
        low, sep, high = token.partition("-")
        try:
            if sep and low:
                first, last = int(low), int(high)
                if last < first:
                    raise ValueError
                values.extend(range(first, last + 1))
            else:
                values.append(int(token))
        except ValueError:
            raise ValueError(f"expected ints or ranges like 0-31, got {token!r}") from None
    if not values:
        raise ValueError("expected at least one int")
    return tuple(values)


def _parse_bool(text: str) -> bool:
    value = text.strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


class _NoneValue:
    """What ``--x none`` parses to for an optional field (argparse's None means "not given")."""

    def __repr__(self) -> str:
        return "None"


NONE = _NoneValue()


def _or_none(kind: Any):
    def parse(text: str):
        return NONE if text.strip().lower() in ("none", "null") else kind(text)

    parse.__name__ = getattr(kind, "__name__", "value")  # argparse names the type in its errors
    return parse


def _option_type(annotation: Any) -> tuple[Any, dict]:
    origin = typing.get_origin(annotation)
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if origin in (list, tuple, Sequence) and args:
        return args[0], {"nargs": "+"}
    if origin in (typing.Union, types.UnionType) and args:  # Optional[X] and X | None: "none" too
        kind, extra = _option_type(args[0])
        if type(None) in typing.get_args(annotation) and not extra and kind is not bool:
            return _or_none(kind), extra
        return kind, extra
    if annotation is bool:
        return bool, {"action": argparse.BooleanOptionalAction}
    return annotation, {}


def _leaves(cls: type, prefix: str = ""):
    """``(dotted name, field, type hint)`` of every init field, nested dataclasses expanded."""
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        if not field.init:
            continue
        hint = hints[field.name]
        if dataclasses.is_dataclass(hint):
            yield from _leaves(hint, f"{prefix}{field.name}.")
        else:
            yield f"{prefix}{field.name}", field, hint


def parse_config(cls: type[T], argv: Sequence[str] | None = None, description: str = "") -> T:
    """Builds ``cls`` (a dataclass, nested ones allowed) from its defaults and options.

    Examples:
        >>> from torchrl_stereonav.config import PRESETS, ExperimentConfig
        >>> config = parse_config(ExperimentConfig, ["--seeds", "0-2", "5", "--agent.lam", "0",
        ...                                          "--env.max-episode-steps", "100"])
        >>> config.seeds, config.agent.lam, config.env.max_episode_steps, config.agent.alpha
        ((0, 1, 2, 5), 0.0, 100, 0.6)
        >>> parse_config(ExperimentConfig, ["--env.no-column-features", "--agent.split", "false"]).agent.split
        False
        >>> parse_config(ExperimentConfig, ["--agent.loop_window", "none"]).agent.loop_window is None
        True
        >>> best = parse_config(ExperimentConfig, ["--preset", "best", "--agent.alpha", "0.5"])
        >>> best.agent == PRESETS["best"].replace(alpha=0.5)
        True
    """
    parser = argparse.ArgumentParser(description=description)
    leaves = list(_leaves(cls))
    for name, field, hint in leaves:
        kind, extra = _option_type(hint)
        names = [f"--{name}"]
        if "_" in name:
            names.append(f"--{name.replace('_', '-')}")
        help_text = field.metadata.get("help", "")
        if "action" in extra:  # --x, --x false, and --no-x (--env.no-x for a nested one)
            parser.add_argument(*names, dest=name, default=None, help=help_text, nargs="?", const=True,
                                type=_parse_bool)  # fmt: skip
            head, _, leaf = name.rpartition(".")
            negated = f"--{head + '.' if head else ''}no-{leaf}"
            parser.add_argument(*{negated, negated.replace("_", "-")}, dest=name, action="store_const", const=False,
                                help=argparse.SUPPRESS)  # fmt: skip
        elif kind is int and extra.get("nargs") == "+":  # int tuples take ranges
            parser.add_argument(*names, dest=name, default=None, help=help_text, nargs="+")
        else:
            parser.add_argument(*names, dest=name, type=kind, default=None, help=help_text, **extra)
    given = {k: v for k, v in vars(parser.parse_args(argv)).items() if v is not None}
    for name, _, hint in leaves:
        kind, extra = _option_type(hint)
        if name in given and extra.get("nargs") == "+":
            try:
                given[name] = parse_seeds(given[name]) if kind is int else tuple(given[name])
            except ValueError as error:
                parser.error(f"--{name}: {error}")
    try:
        default = None
        names = {f.name for f in dataclasses.fields(cls)}
        if {"preset", "agent"} <= names:  # --agent.* options apply on top of the chosen preset
            default = cls(**({"preset": given["preset"]} if "preset" in given else {}))
        return _build(cls, given, default=default)
    except (TypeError, ValueError) as error:
        parser.error(str(error))


def _build(cls: type, given: dict, prefix: str = "", default: Any = None):
    hints = typing.get_type_hints(cls)
    values = {}
    for field in dataclasses.fields(cls):
        if not field.init:
            continue
        name = f"{prefix}{field.name}"
        if dataclasses.is_dataclass(hints[field.name]):
            if any(k.startswith(name + ".") for k in given):
                if default is not None:
                    base = getattr(default, field.name)
                elif field.default_factory is not dataclasses.MISSING:
                    base = field.default_factory()
                else:
                    base = None if field.default is dataclasses.MISSING else field.default
                values[field.name] = _build(hints[field.name], given, name + ".", base)
        elif name in given:
            values[field.name] = None if given[name] is NONE else given[name]
    if default is not None:
        return dataclasses.replace(default, **values)
    return cls(**values)


@dataclasses.dataclass
class RunOptions:
    """What every recipe takes about its output folder (mixed into its config).

    Attributes:
        out: the run directory.
        overwrite: replace whatever ``out`` holds (a finished or another run).
        resume: continue the interrupted run in ``out`` from its checkpoint, to the
            result an uninterrupted run gives (the config must be the same).
        progress: tqdm progress bars.
        logger: the TorchRL logger (``get_logger``) the run logs to, in ``out``:
            ``csv`` (default), ``tensorboard``, ``wandb`` or ``mlflow``.
    """

    out: Path = dataclasses.field(default=Path("runs/run"), metadata={"help": "output directory"})
    overwrite: bool = dataclasses.field(default=False, metadata={"help": "replace what --out holds"})
    resume: bool = dataclasses.field(default=False, metadata={"help": "continue the interrupted run in --out"})
    progress: bool = dataclasses.field(default=True, metadata={"help": "tqdm progress bars"})
    logger: str = dataclasses.field(default="csv", metadata={"help": "csv, tensorboard, wandb or mlflow"})


@dataclasses.dataclass
class TrainOptions(RunOptions):
    """:class:`RunOptions` of a recipe that trains a batch of seeded runs (one process:
    the fused loop steps every seed; processes and machines are :mod:`~torchrl_stereonav.sweep`'s)."""


# Options that change how a run is carried out, not what it computes.
_RUN_ONLY = ("overwrite", "resume", "progress", "logger")
# TorchRL's loggers (torchrl.record.loggers.get_logger) and the package each needs.
LOGGERS = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}
STATUS = "status.json"
CHECKPOINT = "resume.pt"


class RunDirectory:
    """A recipe's output folder: one run's results, never mixed with another's.

    A fresh folder gets ``config.json`` and ``status.json`` (``complete: false``
    until :meth:`complete`). A folder that is not empty is refused unless
    ``overwrite`` (it is emptied) or ``resume`` (it must hold an incomplete run of
    the same config; :attr:`state` is then its last checkpoint, or None if it had
    none yet, and the folder is emptied; with ``keep_on_resume`` it is kept as it is). Checkpoints (:meth:`save`) are written atomically to ``resume.pt``
    and read back with ``torch.load(weights_only=True)``.

    Raises:
        SystemExit: with the reason, when the folder cannot be used as asked.

    Examples:
        >>> import tempfile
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

    def __init__(self, config: Any, *, resumable: bool = True, keep_on_resume: bool = False) -> None:
        self.path = Path(config.out)
        self.config = config_to_dict(config)
        self.state: dict | None = None
        self.resumed = False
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

    def _status(self, **fields) -> None:
        write_json(self.path / STATUS, {**(self._read(STATUS) or {}), **fields})

    def save(self, state: dict) -> None:
        """Writes the recipe's checkpoint atomically (:func:`save_atomic`)."""
        save_atomic(state, self.path / CHECKPOINT)

    def interrupted(self) -> None:
        """Marks the run interrupted (``--resume`` continues it)."""
        self._status(complete=False, interrupted=True)

    def complete(self) -> None:
        """Marks the run complete and drops its resume checkpoint."""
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


def start_run(cls: type[T], argv: Sequence[str] | None, *, description: str, exp_name: str,
              resumable: bool = True, keep_on_resume: bool = False):  # fmt: skip
    """The start every recipe shares: parse and validate the config (nothing is written
    for invalid options), take the run directory (:class:`RunDirectory`: refuses a
    non-empty ``--out`` unless ``--overwrite`` or ``--resume``), and open the TorchRL
    logger of ``--logger`` (``get_logger``; CSV by default) in it. On resume the
    recipe replays its checkpointed records: CSV logs are removed first and so
    rebuilt exactly; the other loggers keep what they had and get the replayed
    records again. With ``resumable=False`` (a recipe without checkpoints)
    ``--resume`` restarts the run from scratch, which gives the same result; with
    ``keep_on_resume`` (a sweep) the folder is kept as the state to continue from.

    Returns:
        ``(config, logger, run_directory)``. (Printing the config is the recipe's job.)
    """
    import importlib.util

    from torchrl.record.loggers import get_logger

    config = parse_config(cls, argv, description=description)
    kind = getattr(config, "logger", "csv")
    if kind not in LOGGERS:
        raise SystemExit(f"error: --logger must be one of {sorted(LOGGERS)}, got {kind!r}")
    if LOGGERS[kind] is not None and importlib.util.find_spec(LOGGERS[kind]) is None:
        raise SystemExit(f"error: --logger {kind} needs the {LOGGERS[kind]} package: pip install {LOGGERS[kind]}")
    run = RunDirectory(config, resumable=resumable, keep_on_resume=keep_on_resume)
    if run.resumed and kind == "csv":  # the replayed records rebuild the CSV logs exactly
        import shutil

        shutil.rmtree(run.path / exp_name, ignore_errors=True)
    return config, get_logger(kind, logger_name=str(config.out), experiment_name=exp_name), run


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
