"""What a benchmark's JSON says about where it came from: the commit and the command."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def stamp() -> dict:
    """``{"commit": HEAD's hash (with "+changes" when tracked files other than the benchmarks'
    outputs differ from it), "command"}``;
    the commit is None outside a git checkout."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                check=True).stdout.strip()  # fmt: skip
        # The benchmarks' own outputs (results/, docs/figures/) are not changes to what ran.
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!results",
                                ":!docs/figures"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
        commit += "+changes" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {"commit": commit, "command": " ".join(["python", *sys.argv])}
