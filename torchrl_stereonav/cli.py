"""Command-line overrides for recipe config dataclasses.

Every field of a recipe's config dataclass becomes a ``--field_name`` option
(dashes also accepted) with the field's type, so ``--episodes 20`` or
``--seeds 0 1 2`` override the defaults. Library code never prints; recipes
print the resolved config themselves.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any, Sequence, TypeVar

__all__ = ["config_to_dict", "parse_config", "start_run", "write_json"]

T = TypeVar("T")


def _option_type(annotation: Any) -> tuple[type, dict]:
    origin = typing.get_origin(annotation)
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if origin in (list, tuple, Sequence) and args:
        return args[0], {"nargs": "+"}
    if origin in (typing.Union, types.UnionType) and args:  # Optional[X] and X | None
        return _option_type(args[0])
    if annotation is bool:
        return bool, {"action": argparse.BooleanOptionalAction}
    return annotation, {}


def parse_config(cls: type[T], argv: Sequence[str] | None = None, description: str = "") -> T:
    """Builds ``cls`` (a dataclass) from its defaults and command-line overrides.

    Examples:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Config:
        ...     episodes: int = 400
        ...     seeds: tuple[int, ...] = (0,)
        ...     plot: bool = True
        ...     limit: int | None = None
        >>> parse_config(Config, ["--episodes", "20", "--seeds", "1", "2", "--no-plot", "--limit", "3"])
        Config(episodes=20, seeds=(1, 2), plot=False, limit=3)
    """
    hints = typing.get_type_hints(cls)
    parser = argparse.ArgumentParser(description=description)
    for field in dataclasses.fields(cls):
        kind, extra = _option_type(hints[field.name])
        names = [f"--{field.name}"]
        if "_" in field.name:
            names.append(f"--{field.name.replace('_', '-')}")
        help_text = field.metadata.get("help", "")
        if "action" in extra:
            parser.add_argument(*names, dest=field.name, default=None, help=help_text, **extra)
        else:
            parser.add_argument(*names, dest=field.name, type=kind, default=None, help=help_text,
                                **extra)  # fmt: skip
    values = {k: v for k, v in vars(parser.parse_args(argv)).items() if v is not None}
    for field in dataclasses.fields(cls):
        if field.name in values and typing.get_origin(hints[field.name]) is tuple:
            values[field.name] = tuple(values[field.name])
    return cls(**values)


def config_to_dict(config: Any) -> dict:
    """A JSON-ready dict of a (possibly nested) config dataclass."""

    def convert(value: Any) -> Any:
        if isinstance(value, Path):
            return str(value)
        if isinstance(value, (list, tuple)):
            return [convert(v) for v in value]
        if isinstance(value, dict):
            return {k: convert(v) for k, v in value.items()}
        return value

    return {k: convert(v) for k, v in dataclasses.asdict(config).items()}


def write_json(path: Path, payload: dict) -> None:
    """Writes ``payload`` as indented JSON, creating the parent folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")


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
