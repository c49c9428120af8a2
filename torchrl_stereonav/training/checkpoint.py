"""Checkpoints of an :class:`~torchrl_stereonav.training.OnlineTrainer`: written atomically,
read without executing code (``torch.load(weights_only=True)``), validated before anything is applied."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import torch

from torchrl_stereonav._io import save_atomic
from torchrl_stereonav.config import AgentConfig
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig, StereoNavEnv

from torchrl_stereonav.training.loop import OnlineTrainer
from torchrl_stereonav.training.state import concat_runs, runs_mismatch, select_run

__all__ = ["load_checkpoint", "save_checkpoint", "trainer_from_checkpoint", "trainer_from_checkpoints"]


def save_checkpoint(trainer: OnlineTrainer | dict, path: str | os.PathLike, *, run: int | None = None) -> None:
    """Writes the trainer's :meth:`~OnlineTrainer.state_dict` (or a state dict) atomically;
    with ``run``, that run's alone (:func:`select_run`).

    The checkpoint goes to a temporary file in the same folder that then replaces
    ``path``, so an interrupted save never destroys the previous checkpoint.
    """
    state = trainer if isinstance(trainer, dict) else trainer.state_dict()
    if run is not None:
        state = select_run(state, run)
    save_atomic(state, path)


def _read_checkpoint(path: str | os.PathLike) -> dict:
    """The state dict in ``path``, read without executing code (``weights_only=True``)."""
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise ValueError(f"cannot read checkpoint {str(path)!r}: {error}") from None
    try:
        state = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except Exception as error:  # noqa: BLE001 - torch's unpickler raises many kinds on junk bytes
        # weights_only refuses anything but tensors and plain data, so no code runs.
        raise ValueError(f"{str(path)!r} is not a readable checkpoint ({type(error).__name__}: {error})") from None
    return state


def load_checkpoint(trainer: OnlineTrainer, path: str | os.PathLike) -> None:
    """Loads a checkpoint into ``trainer`` without executing code (``weights_only=True``).

    Raises:
        ValueError: if the file is not a readable checkpoint, or was made by a
            different agent or env.
    """
    state = _read_checkpoint(path)
    try:
        trainer.load_state_dict(state)
    except ValueError as error:
        raise ValueError(f"checkpoint {str(path)!r}: {error}") from None


def trainer_from_checkpoint(path: str | os.PathLike, *, device: Any = None) -> OnlineTrainer:
    """A tabular trainer rebuilt from a checkpoint alone: its env config, batch size, seeds
    and agent are read from the file (without executing code), then its state is loaded.

    Raises:
        ValueError: if the file is not a readable checkpoint of this format.

    Examples:
        >>> import pathlib, tempfile
        >>> trainer = OnlineTrainer(StereoNavEnv(batch_size=[1, 1], seed=[3]))
        >>> _ = trainer.run(episodes=2)
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "seed3.pt"
        >>> save_checkpoint(trainer, path)
        >>> twin = trainer_from_checkpoint(path)
        >>> list(twin.seeds), torch.equal(twin.q.values, trainer.q.values), twin.agent == trainer.agent
        ([3], True, True)
    """
    state = _read_checkpoint(path)
    try:
        return _trainer_from_state(state, device=device)
    except (TypeError, ValueError) as error:
        raise ValueError(f"checkpoint {str(path)!r}: {error}") from None


def trainer_from_checkpoints(paths, *, device: Any = None) -> OnlineTrainer:
    """One tabular trainer of the runs of several checkpoints (an iterable of paths, read
    in one pass), in their order: each a
    trainer of runs (batch ``[R_i, B]``, one env config, agent and ``B``: a recipe's
    per-seed checkpoints), read without executing code and joined
    (:func:`~torchrl_stereonav.training.concat_runs`). Its greedy tests then test every
    run in one kernel call, with each run's own figures (a run's results do not depend
    on the batch).

    Raises:
        ValueError: naming the file, if one is not a readable checkpoint of this format
            or does not join the others (another agent, env config or ``B``).

    Examples:
        >>> import pathlib, tempfile
        >>> folder = pathlib.Path(tempfile.mkdtemp())
        >>> batch = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[5, 9]))
        >>> _ = batch.run(episodes=2)
        >>> for run, seed in enumerate(batch.seeds):
        ...     save_checkpoint(batch, folder / f"seed{seed}.pt", run=run)
        >>> joined = trainer_from_checkpoints([folder / "seed5.pt", folder / "seed9.pt"])
        >>> list(joined.seeds), torch.equal(joined.q.values, batch.q.values)
        ([5, 9], True)
    """
    read = [(path, _read_checkpoint(path)) for path in paths]  # one pass: ``paths`` may be a progress bar
    if not read:
        raise ValueError("paths must name at least one checkpoint")
    paths, states = [path for path, _ in read], [state for _, state in read]
    for path, state in zip(paths, states):
        # (the first state is checked first, against itself, so it is a dict of runs when the others are)
        problem = runs_mismatch(state, states[0]) if isinstance(state, dict) else ("batch_size", None, None)
        if problem is None:
            continue
        key, got, expected = problem
        if key == "batch_size":
            raise ValueError(f"checkpoint {str(path)!r}: not a checkpoint of runs (batch [R, B])")
        if key == "B":
            raise ValueError(f"checkpoint {str(path)!r}: B = {got}, {str(paths[0])!r} has {expected}")
        raise ValueError(f"checkpoint {str(path)!r}: its {key!r} differs from that of {str(paths[0])!r}")
    try:
        return _trainer_from_state(concat_runs(states), device=device)
    except Exception:  # noqa: BLE001 - a file that reads but is not a whole checkpoint: find which
        for path in paths:
            trainer_from_checkpoint(path, device=device)  # raises, naming the file
        raise


def _trainer_from_state(state: dict, *, device: Any = None, logger: Any = None) -> OnlineTrainer:
    """A tabular trainer of the env config, batch size, seeds and agent a
    :meth:`~OnlineTrainer.state_dict` names, with that state loaded."""
    if not isinstance(state, dict) or not isinstance(state.get("env_config"), dict):
        raise ValueError("it holds no 'env_config'")
    agent = state.get("agent")
    if not isinstance(agent, dict):
        raise ValueError("it holds no 'agent'")
    env = StereoNavEnv(StereoNavConfig(**state["env_config"]), batch_size=state.get("batch_size"),
                       seed=state.get("seeds"), device=device)  # fmt: skip
    trainer = OnlineTrainer(env, AgentConfig(**agent), logger=logger)
    trainer.load_state_dict(state)
    return trainer
