"""Writing results and checkpoints: JSON-ready configs, atomic JSON and ``torch.save`` files.

Library modules (the trainer's checkpoints, the sweep runner) write through these; the
command-line layer (:mod:`torchrl_stereonav.cli`) re-exports them for the recipes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["config_to_dict", "save_atomic", "write_json"]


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


def save_atomic(payload: Any, path: str | os.PathLike) -> None:
    """``torch.save(payload)`` to a temporary file in ``path``'s folder that then replaces
    ``path``, so an interrupted save never destroys the previous file."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as file:
            torch.save(payload, file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
