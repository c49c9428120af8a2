"""Helpers the test modules share: ``from helpers import ...`` (pytest puts ``tests/`` on
``sys.path``: the folder has no ``__init__.py``). No test module imports another."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import torch

from torchrl_stereonav.sweep import run_script

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

# Every AgentConfig field in at least one entry: the every-option grids of the fused loop
# and of resume (the first 15 are the options users choose between).
OPTIONS = [
    {}, {"trace": "replacing"}, {"loop_as_failure": True}, {"greedy_prob": 1.0}, {"n_x": 320},
    {"split": False}, {"loop_window": None}, {"alpha_visits": 10}, {"lam": 0.0}, {"forgive_clean": False},
    {"max_cells": 72}, {"n_d": 5, "alpha": 0.3, "gamma": 0.95, "initial_value": 50.0}, {"trace": "replacing_clear", "lost_credit": "pair"},
    {"lost_credit": "pair", "alpha_visits": 10}, {"split_visits": 30, "loop_window": None},
    {"split_mixed": True, "lost_credit": "pair", "alpha_visits": 10, "loop_window": None},
    {"boundary_visits": 4, "boundary_margin": 1.0, "boundary_min": 1, "lost_credit": "pair", "loop_window": None},
    {"boundary_visits": 4, "boundary_margin": 1.0, "boundary_min": 2, "boundary_values": True, "loop_window": None},
    {"boundary_visits": 3, "boundary_margin": 5.0, "boundary_rule": "value", "lost_credit": "pair"},
    {"lost_credit": "pair", "lost_trace_weight": 0.25, "alpha_visits": 10},
    {"split_visits": 30, "loop_window": None, "lost_credit": "pair", "forgive_untried": True},
    {"n_x": 3, "boundary_visits": 5, "boundary_margin": 5.0, "boundary_halve_above": 20, "loop_window": None,
     "lost_credit": "pair", "forgive_untried": True},
    {"n_x": 3, "split_visits": 20, "loop_window": None, "forgive_untried": True, "untried_value": 40.0},
    {"n_x": 3, "split_visits": 40, "loop_window": 4, "loop_halves": True, "forgive_untried": True},
    {"n_x": 3, "n_d": 2, "split_visits": 20, "loop_window": None, "forgive_untried": True, "shared_d_cuts": True},
    {"shared_d_cuts": True, "split_mixed": True, "lost_credit": "pair", "max_cells": 90},
    {"untried_bonus": 200.0, "lost_credit": "pair", "alpha_visits": 10},
    {"boundary_visits": 4, "boundary_margin": 0.5, "boundary_min": 2, "boundary_rule": "ks", "loop_window": None},
    {"boundary_visits": 5, "boundary_margin": 2.0, "boundary_rule": "variance", "lost_credit": "pair", "n_d": 6},
    {"n_x": 3, "n_d": 4, "untried_bonus": 30.0, "split_visits": 25, "loop_window": None, "forgive_untried": True},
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
