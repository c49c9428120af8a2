"""Command-line options for recipe configs: every field, nested ones as dotted names.

A recipe's config is a dataclass whose fields may themselves be config
dataclasses (``env: StereoNavConfig``, ``agent: AgentConfig``, ``eval:
EvalConfig``). Every leaf field becomes an option: ``--episodes 20``,
``--agent.lam 0``, ``--env.max_episode_steps 100`` (dashes also accepted:
``--agent.alpha-visits 10``). Booleans take ``--progress``, ``--no-progress``,
``--env.no-column-features`` or ``--agent.split false``. Integer tuples accept
ranges: ``--seeds 0-31``, ``--seeds 0 3 5-7``. Library code never prints; recipes print the resolved
config themselves.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import types
import typing
from pathlib import Path
from typing import Any, Sequence, TypeVar

__all__ = ["config_to_dict", "parse_config", "parse_seeds", "start_run", "write_json"]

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


def _option_type(annotation: Any) -> tuple[Any, dict]:
    origin = typing.get_origin(annotation)
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if origin in (list, tuple, Sequence) and args:
        return args[0], {"nargs": "+"}
    if origin in (typing.Union, types.UnionType) and args:  # Optional[X] and X | None
        return _option_type(args[0])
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
        >>> from torchrl_stereonav.config import ExperimentConfig
        >>> config = parse_config(ExperimentConfig, ["--seeds", "0-2", "5", "--agent.lam", "0",
        ...                                          "--env.max-episode-steps", "100"])
        >>> config.seeds, config.agent.lam, config.env.max_episode_steps, config.agent.alpha
        ((0, 1, 2, 5), 0.0, 100, 0.6)
        >>> parse_config(ExperimentConfig, ["--env.no-column-features", "--agent.split", "false"]).agent.split
        False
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
        return _build(cls, given)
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
            values[field.name] = given[name]
    if default is not None:
        return dataclasses.replace(default, **values)
    return cls(**values)


def config_to_dict(config: Any) -> dict:
    """A JSON-ready dict of a (possibly nested) config dataclass (init fields only)."""

    def convert(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
        if isinstance(value, Path):
            return str(value)
        if isinstance(value, (list, tuple)):
            return [convert(v) for v in value]
        if isinstance(value, dict):
            return {k: convert(v) for k, v in value.items()}
        return value

    return convert(config)


def write_json(path: Path, payload: dict) -> None:
    """Writes ``payload`` as indented JSON atomically (a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    with os.fdopen(handle, "w") as file:
        file.write(json.dumps(payload, indent=2, sort_keys=False) + "\n")
    os.replace(temporary, path)


def start_run(cls: type[T], argv: Sequence[str] | None, *, description: str, exp_name: str):
    """The start every recipe shares: parse the config, create ``config.out``, write
    ``config.json`` there and open a TorchRL CSV logger in it.

    Returns:
        ``(config, logger)``. (Printing the config is the recipe's job.)
    """
    from torchrl.record.loggers.csv import CSVLogger

    config = parse_config(cls, argv, description=description)
    config.out.mkdir(parents=True, exist_ok=True)
    write_json(config.out / "config.json", config_to_dict(config))
    return config, CSVLogger(exp_name=exp_name, log_dir=str(config.out))
