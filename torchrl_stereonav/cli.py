"""Command-line options for recipe configs, with tyro: every field, nested ones as dotted names.

A recipe's config is a dataclass whose fields may themselves be config
dataclasses (``env: StereoNavConfig``, ``agent: AgentConfig``, ``eval:
EvalConfig``). Every leaf field becomes an option: ``--episodes 20``,
``--agent.lam 0``, ``--env.max_episode_steps 100`` (dashes also accepted:
``--agent.alpha-visits 10``; Hydra's ``agent.lam=0`` too). Booleans are flags:
``--progress`` / ``--no-progress``, ``--env.no-column-features``, ``--agent.no-split``.
Optional fields take ``None``. Integer tuples accept ranges: ``--seeds 0-31``,
``--seeds 0 3 5-7``. ``--help`` shows every option with its help text and default, and
a misspelt option is refused with the nearest ones. Library code never prints; recipes
print the resolved config themselves.

:func:`start_run` also takes the run's output folder (:class:`RunDirectory`): a
non-empty ``--out`` is refused unless ``--overwrite`` or ``--resume``, and
nothing is written before every option has been validated. :class:`Interrupt`
turns Ctrl-C into a stop at the next learning step (then a checkpoint), and
:class:`exit_on_interrupt` ends a recipe with status 130 and its message.
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from pathlib import Path
from typing import Any, Sequence, TypeVar

import tyro
from tyro.constructors import ConstructorRegistry, PrimitiveConstructorSpec

from torchrl_stereonav._io import config_to_dict, save_atomic, write_json  # noqa: F401  (re-exported)
from torchrl_stereonav.config import EvalConfig, check_device, check_real, check_seeds
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig
from torchrl_stereonav.rundir import Interrupt, RunDirectory, exit_on_interrupt, run_main  # noqa: F401  (re-exported)

__all__ = ["CheckpointOptions", "Interrupt", "RunDirectory", "RunOptions", "StackedOptions", "TrainOptions", "check_logger", "config_to_dict", "exit_on_interrupt", "run_main",
           "option_names", "parse_config", "parse_seeds", "save_atomic", "start_logger", "start_run", "write_json"]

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


def _int_tuples(info):
    """tyro rule: ``tuple[int, ...]`` options (``--seeds``) take ints and ranges (:func:`parse_seeds`)."""
    if info.type != tuple[int, ...]:
        return None
    return PrimitiveConstructorSpec(
        nargs="*", metavar="INT|A-B", instance_from_str=parse_seeds,
        is_instance=lambda value: isinstance(value, tuple) and all(isinstance(v, int) for v in value),
        str_from_instance=lambda value: [str(v) for v in value],
    )  # fmt: skip


def _registry() -> ConstructorRegistry:
    registry = ConstructorRegistry()
    registry.primitive_rule(_int_tuples)
    return registry


def _options(cls: type, prefix: str = "") -> dict[str, Any]:
    """``{dotted name: type hint}`` of every init field of ``cls``, nested dataclasses
    expanded; a field marked ``tyro.conf.arg(prefix_name=False)`` (a learner's ``frames``:
    :data:`~torchrl_stereonav.neural.trainer.BUDGET`) goes by its own name, as tyro shows it."""
    hints = typing.get_type_hints(cls, include_extras=True)
    options: dict[str, Any] = {}
    for field in dataclasses.fields(cls):
        if not field.init:
            continue
        hint, marks = hints[field.name], ()
        if typing.get_origin(hint) is typing.Annotated:
            hint, *marks = typing.get_args(hint)
        if dataclasses.is_dataclass(hint):
            options.update(_options(hint, f"{prefix}{field.name}."))
        else:
            own = any(getattr(mark, "prefix_name", None) is False for mark in marks)
            options[field.name if own else f"{prefix}{field.name}"] = hint
    return options


def option_names(cls: type) -> list[str]:
    """The dotted name of every option of the config dataclass ``cls`` (nested ones expanded).

    Examples:
        >>> from torchrl_stereonav.config import ExperimentConfig
        >>> names = option_names(ExperimentConfig)
        >>> names[:2], "agent.lam" in names, "env.max_episode_steps" in names
        (['seeds', 'preset'], True, True)
    """
    return list(_options(cls))


def _normalized(argv: Sequence[str], options: dict[str, Any]) -> list[str]:
    """Two spellings tyro does not take, as tyro's: Hydra's ``agent.lam=0`` as ``--agent.lam 0``
    (for the config's own option names only, so that a value such as sweep's ``--common
    episodes=10`` stays as it is), and ``none`` / ``null`` for an optional field as ``None``."""
    known = {name.replace("-", "_"): hint for name, hint in options.items()}
    optional = {name for name, hint in known.items() if type(None) in typing.get_args(hint)}
    out: list[str] = []
    for i, token in enumerate(argv):
        key, sep, value = token.partition("=")
        follows_option = i > 0 and argv[i - 1].startswith("--") and "=" not in argv[i - 1]
        if sep and not token.startswith("-") and key.replace("-", "_") in known and not follows_option:
            out += [f"--{key}", value]
        elif sep and token.startswith("--") and key[2:].replace("-", "_") in known:
            out += [key, value]
        else:
            out.append(token)
    for i in range(1, len(out)):
        if out[i].lower() in ("none", "null") and out[i - 1][2:].replace("-", "_") in optional:
            out[i] = "None"
    return out


def _peek(argv: Sequence[str], option: str) -> str | None:
    """The last value given to ``option`` (``--preset best`` or ``--preset=best``)."""
    value = None
    for i, token in enumerate(argv):
        if token == option and i + 1 < len(argv):
            value = argv[i + 1]
        elif token.startswith(option + "="):
            value = token.partition("=")[2]
    return value


def parse_config(cls: type[T], argv: Sequence[str] | None = None, description: str = "") -> T:
    """Builds ``cls`` (a dataclass, nested ones allowed) from its defaults and options, with
    `tyro <https://brentyi.github.io/tyro/>`_.

    Every field is an option, nested ones dotted (``--agent.lam 0``, ``--env.max_episode_steps
    100``; dashes and underscores alike), with the help text of the field's docstring entry or
    ``metadata["help"]`` and its default in ``--help``. Booleans are flags (``--agent.split`` /
    ``--agent.no-split``), optional fields take ``None`` (or ``none``, ``null``), int tuples take ranges (``--seeds 0-31``,
    ``--seeds 0 3 5-7``), and Hydra's spelling works too (``agent.lam=0``). A misspelt option
    is refused with the nearest ones. With a ``preset`` field beside ``agent``, ``--agent.*``
    options apply on top of the chosen preset. Invalid values exit with status 2 and the
    config's own message (its ``__post_init__`` checks), before a recipe writes anything.

    Examples:
        >>> from torchrl_stereonav.config import PRESETS, ExperimentConfig
        >>> config = parse_config(ExperimentConfig, ["--seeds", "0-2", "5", "--agent.lam", "0",
        ...                                          "--env.max-episode-steps", "100"])
        >>> config.seeds, config.agent.lam, config.env.max_episode_steps, config.agent.alpha
        ((0, 1, 2, 5), 0.0, 100, 0.6)
        >>> parse_config(ExperimentConfig, ["--env.no-column-features", "--agent.no-split"]).agent.split
        False
        >>> parse_config(ExperimentConfig, ["--agent.loop_window", "None"]).agent.loop_window is None
        True
        >>> best = parse_config(ExperimentConfig, ["--preset", "best", "agent.alpha=0.5"])
        >>> best.agent == PRESETS["best"].replace(alpha=0.5)
        True
    """
    argv = _normalized(list(sys.argv[1:] if argv is None else argv), _options(cls))
    default: dict[str, Any] = {}  # tyro.cli(default=...) only for a preset; tyro.MISSING means "required"
    if {"preset", "agent"} <= {f.name for f in dataclasses.fields(cls)}:
        preset = _peek(argv, "--preset")
        try:
            default["default"] = cls(**({} if preset is None else {"preset": preset}))
        except (TypeError, ValueError) as error:
            sys.stderr.write(f"error: --preset: {error}\n")
            raise SystemExit(2) from None
    return tyro.cli(cls, args=argv, description=description or None, registry=_registry(), **default)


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
        figures: draw the recipe's PNG figures (if it draws any); ``--no-figures`` writes
            the same JSON, logs and checkpoints without them. A sweep's cells run so (the
            sweep draws its own): one figure takes about 0.2 s to render on a 2-core CPU,
            more than a small cell's training.
    """

    out: Path = dataclasses.field(default=Path("runs/run"), metadata={"help": "output directory"})
    overwrite: bool = dataclasses.field(default=False, metadata={"help": "replace what --out holds"})
    resume: bool = dataclasses.field(default=False, metadata={"help": "continue the interrupted run in --out"})
    progress: bool = dataclasses.field(default=True, metadata={"help": "tqdm progress bars"})
    logger: str = dataclasses.field(default="csv", metadata={"help": "csv, tensorboard, wandb or mlflow"})
    figures: bool = dataclasses.field(default=True, metadata={"help": "draw the PNG figures (--no-figures: none)"})


@dataclasses.dataclass
class TrainOptions(RunOptions):
    """:class:`RunOptions` of a recipe that trains a batch of seeded runs (one process:
    the fused loop steps every seed; processes and machines are :mod:`~torchrl_stereonav.sweep`'s)."""


@dataclasses.dataclass
class CheckpointOptions(TrainOptions):
    """:class:`TrainOptions` of a recipe that trains through
    :func:`~torchrl_stereonav.experiment.train_episodes`, with resume checkpoints.

    Attributes:
        checkpoint_every: episodes between the points at which a resume checkpoint may be
            written (the slowest run's multiples of it).
        checkpoint_seconds: a resume checkpoint is written at such a point only when this
            many seconds have passed since the last one (or since the start); Ctrl-C and the
            end of training always write one (so a failing test stage loses no training; a
            complete run deletes it). 0: at every point. A checkpoint of 64 runs is about
            80 MB, and the Figure 6 recipe's 400 episodes take a few seconds, so by default
            a short run writes only the last.
    """

    checkpoint_every: int = dataclasses.field(default=50, metadata={"help": "episodes between resume checkpoint points"})
    checkpoint_seconds: float = dataclasses.field(
        default=60.0, metadata={"help": "seconds between resume checkpoints (0: at every point; Ctrl-C and the end of "
                                   "training: always)"})

    def __post_init__(self) -> None:
        from torchrl_stereonav.config import check_int, check_real

        check_int("checkpoint_every", self.checkpoint_every, 1)
        check_real("checkpoint_seconds", self.checkpoint_seconds, 0.0, float("inf"))


@dataclasses.dataclass
class StackedOptions(RunOptions):
    """The options of a stacked-network recipe besides its learner's (mixed into its config).

    Attributes:
        seeds: the runs, trained as one program.
        device: torch device of the env's outputs, the networks and the replay.
        checkpoint_seconds: seconds between resume checkpoints (Ctrl-C always writes one).
        env: the task; ``--env.pixel_block`` for a learner on pixels.
        eval: the greedy tests.
    """

    seeds: tuple[int, ...] = dataclasses.field(default=tuple(range(8)),
                                               metadata={"help": "run seeds, e.g. 0-31 (one program)"})  # fmt: skip
    device: str = dataclasses.field(default="cpu", metadata={"help": "torch device of the env's outputs and networks"})
    checkpoint_seconds: float = dataclasses.field(default=60.0, metadata={"help": "seconds between resume checkpoints"})
    env: StereoNavConfig = dataclasses.field(default_factory=StereoNavConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_device("device", self.device)
        check_real("checkpoint_seconds", self.checkpoint_seconds, 0.0, float("inf"))
        learner = getattr(self, "learner", None)
        if learner is not None and learner.observation == "pixels" and self.env.pixel_block is None:
            raise ValueError("observation 'pixels' reads the env's network-resolution images: give the env a "
                             "pixel_block, e.g. --env.pixel_block 240 4")  # fmt: skip


# TorchRL's loggers (torchrl.record.loggers.get_logger) and the package each needs.
LOGGERS = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def start_run(cls: type[T], argv: Sequence[str] | None, *, description: str, exp_name: str,
              resumable: bool = True, keep_on_resume: bool = False, replays_logs: bool = True):  # fmt: skip
    """The start every recipe shares: parse and validate the config (nothing is written
    for invalid options), take the run directory (:class:`RunDirectory`: refuses a
    non-empty ``--out`` unless ``--overwrite`` or ``--resume``), and open the TorchRL
    logger of ``--logger`` (``get_logger``; CSV by default) in it. On resume the
    recipe replays its checkpointed records: CSV logs are removed first and so
    rebuilt exactly; the other loggers keep what they had and get the replayed
    records again. With ``resumable=False`` (a recipe without checkpoints)
    ``--resume`` restarts the run from scratch, which gives the same result; with
    ``keep_on_resume`` (a sweep) the folder is kept as the state to continue from. A recipe
    that does not replay what it logged before (``replays_logs=False``: the DQN recipes, whose
    finished seeds keep their logs) keeps its CSV logs on resume.

    Returns:
        ``(config, logger, run_directory)``. (Printing the config is the recipe's job.)
    """
    config = parse_config(cls, argv, description=description)
    kind = getattr(config, "logger", "csv")
    check_logger(kind)
    opened = []

    def open_logger(run: RunDirectory) -> None:
        if run.resumed and kind == "csv" and replays_logs:  # the replayed records rebuild the CSV logs exactly
            import shutil

            shutil.rmtree(run.path / exp_name, ignore_errors=True)
        opened.append(start_logger(kind, run.path, exp_name))
        run.logger = opened[0]  # flushed with every checkpoint, interrupt and completion

    run = RunDirectory(config, resumable=resumable, keep_on_resume=keep_on_resume, before_write=open_logger)
    return config, opened[0], run


def check_logger(kind: str) -> None:
    """Refuses a ``--logger`` that is not one of :data:`LOGGERS` or whose package is not
    installed: one line on stderr and exit code 2, as every refused option."""
    import importlib.util

    message = None
    if kind not in LOGGERS:
        message = f"error: --logger must be one of {sorted(LOGGERS)}, got {kind!r}"
    elif LOGGERS[kind] is not None and importlib.util.find_spec(LOGGERS[kind]) is None:
        message = f"error: --logger {kind} needs the {LOGGERS[kind]} package: pip install {LOGGERS[kind]}"
    if message is not None:
        print(message, file=sys.stderr)
        raise SystemExit(2)


def start_logger(kind: str, folder: Path, exp_name: str):
    """TorchRL's ``get_logger(kind)`` logging into ``folder`` (for ``csv``, its ``CSVLogger`` as
    :class:`~torchrl_stereonav.loggers.BufferedCSVLogger`: the same files, rows written in
    batches); a logger that cannot start
    (wandb without an API key, say) leaves nothing behind: what it created in ``folder`` is
    removed (``folder`` too, if it did not exist) and the recipe ends with one line
    (``SystemExit``) naming the logger and its error."""
    import shutil

    from torchrl.record.loggers import get_logger

    check_logger(kind)
    folder = Path(folder)
    existed = folder.exists()
    before = set(folder.iterdir()) if existed else set()
    try:
        if kind == "csv":  # get_logger("csv")'s CSVLogger, with its rows written in batches
            from torchrl_stereonav.loggers import BufferedCSVLogger

            return BufferedCSVLogger(exp_name=exp_name, log_dir=str(folder), video_format="mp4")
        return get_logger(kind, logger_name=str(folder), experiment_name=exp_name)
    except Exception as error:  # noqa: BLE001 - every logger fails its own way
        if not existed:
            shutil.rmtree(folder, ignore_errors=True)
        else:
            for path in set(folder.iterdir()) - before:
                shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
        message = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise SystemExit(f"error: --logger {kind} could not start ({type(error).__name__}: {message}); "
                         f"nothing was written to {folder}") from None
