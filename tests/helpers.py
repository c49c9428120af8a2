"""Helpers the test modules share: ``from helpers import ...`` (pytest puts ``tests/`` on
``sys.path``: the folder has no ``__init__.py``). No test module imports another."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import torch

from torchrl_stereonav.sweep import run_script

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

# Every AgentConfig field in at least one entry, and the presets' combinations: the
# every-option grids of the fused loop and of resume.
OPTIONS = [
    {}, {"trace": "replacing"}, {"greedy_prob": 1.0}, {"n_x": 320}, {"split": False}, {"loop_window": None},
    {"alpha_visits": 10}, {"lam": 0.0}, {"forgive_clean": False}, {"max_cells": 72},
    {"n_d": 5, "alpha": 0.3, "gamma": 0.95}, {"trace": "replacing_clear", "lost_credit": "pair"},
    {"lost_credit": "pair", "alpha_visits": 10}, {"split_visits": 30, "loop_window": None},
    {"split_visits": 30, "loop_window": None, "lost_credit": "pair", "forgive_untried": True},
    {"n_x": 3, "split_visits": 20, "loop_window": 4, "forgive_untried": True, "max_cells": 40},
]  # fmt: skip


def assert_same_state(a, b, path="state"):
    """Recursive exact equality of two (nested) state dicts."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_same_state(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{path}/{i}")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), path
    else:
        assert a == b, path


def same_records(a, b) -> bool:
    """Whether two episode-record TensorDicts hold the same episodes in the same order,
    column for column (dtypes too)."""
    return (a.batch_size == b.batch_size and sorted(a.keys()) == sorted(b.keys())
            and all(a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]) for k in a.keys()))  # fmt: skip


def summary_of(stdout: str, seeds: int) -> str:
    """A recipe's last line, checked to be its summary line
    (:func:`~torchrl_stereonav.stats.summary_line`): ``summary: name figure, ..., N seeds, X s``."""
    import re

    last = stdout.strip().splitlines()[-1]
    assert re.match(rf"summary: (.+ \S+(?: \[\S+, \S+\])?, )+{seeds} seeds?, \d+\.\d s", last), last
    return last


def run_recipe(name: str, *args: str) -> None:
    """``python recipes/name args``, in this process (:func:`torchrl_stereonav.sweep.run_script`)."""
    run_script(RECIPES / name, args)


def interrupt_at(monkeypatch, step: int) -> None:
    """A real Ctrl-C (SIGINT to this process) at the trainer's ``step``-th step: the fused
    loop runs one step per chunk, and the signal comes with the ``step``-th chunk."""
    from torchrl_stereonav.training import loop as training
    from torchrl_stereonav.core import loop

    original, count = loop.train_chunk, [0]

    def chunk_and_maybe_interrupt(*args):  # counts chunks: the call of the group of run 0 (args[-2], first_run)
        count[0] += args[-2] == 0
        if count[0] == step and args[-2] == 0:
            os.kill(os.getpid(), signal.SIGINT)
        return original(*args)

    monkeypatch.setattr(training, "_CHUNK_ROBOT_STEPS", 1)
    monkeypatch.setattr(loop, "train_chunk", chunk_and_maybe_interrupt)
