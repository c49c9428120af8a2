"""Writing results and checkpoints: JSON-ready configs, atomic JSON and ``torch.save`` files.

Library modules (the trainer's checkpoints, the sweep runner) write through these; the
command-line layer (:mod:`torchrl_stereonav.cli`) re-exports them for the recipes.
"""

from __future__ import annotations

import dataclasses
import errno
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["DiskFullError", "config_to_dict", "save_atomic", "write_json"]


class DiskFullError(OSError):
    """A file could not be written because its disk is full (``errno.ENOSPC``). The message
    names the file and the bytes being written; the previous file is left as it was.

    Examples:
        >>> error = DiskFullError(Path("runs/x/resume.pt"), 54208)
        >>> error.errno == errno.ENOSPC, str(error).startswith("the disk is full: writing runs/x/resume.pt (54,208 bytes)")
        (True, True)
    """

    def __init__(self, path: Path, size: int) -> None:
        super().__init__(errno.ENOSPC, f"the disk is full: writing {path} ({size:,} bytes) failed, and the previous "
                                       "file there is unchanged; free some space and run again")  # fmt: skip
        self.path, self.size = Path(path), size

    def __str__(self) -> str:
        return self.strerror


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
    """Writes ``payload`` as indented JSON atomically (a temporary file, then a rename).

    Raises:
        DiskFullError: when the disk is full (the previous file stays).
    """
    _write_atomic(Path(path), (json.dumps(payload, indent=2, sort_keys=False) + "\n").encode())


def save_atomic(payload: Any, path: str | os.PathLike) -> None:
    """``torch.save(payload)`` to a temporary file in ``path``'s folder that then replaces
    ``path``, so an interrupted save never destroys the previous file. The payload is
    serialized in memory first, so a full disk is one clear error.

    Raises:
        DiskFullError: when the disk is full (the previous file stays).
    """
    import torch

    buffer = io.BytesIO()
    torch.save(payload, buffer)
    _write_atomic(Path(path), buffer.getbuffer())


def _write_atomic(path: Path, data) -> None:
    """``data`` (bytes) to a temporary file beside ``path``, synced, then renamed over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        try:
            _write_all(handle, data)
            os.fsync(handle)
        finally:
            os.close(handle)
        os.replace(temporary, path)
    except BaseException as error:
        Path(temporary).unlink(missing_ok=True)
        if isinstance(error, OSError) and error.errno == errno.ENOSPC:
            raise DiskFullError(path, len(data)) from None
        raise


def _write_all(handle: int, data) -> None:
    """Writes every byte of ``data`` to the file descriptor ``handle``."""
    view = memoryview(data)
    while view:
        view = view[os.write(handle, view):]
