"""What a checkpoint holds beside the components' own state: the episode records (a
TensorDict of one column per key), and one run's slice of a batch of runs' state (and
the join of such slices).

A trainer of R runs (batch ``[R, B]``) checkpoints once; :func:`select_run` slices one
run out of that state (a per-seed checkpoint) and :func:`concat_runs` joins runs into one
batch again. The learner and the trigger slice and join their own state
(``select_run_state`` / ``concat_run_states``); the other per-run entries are ``[R, ...]``
tensors (or per-robot rows) sliced here by position.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_stereonav.core import loop as fused_loop
from torchrl_stereonav.statemap import SplitTrigger
from torchrl_stereonav.tabular.qlambda import WatkinsQLambda

__all__ = [
    "RECORD_KEYS", "cat_records", "concat_runs", "empty_records", "log_records", "records_from_rows", "records_from_tensors",
    "records_to_tensors", "runs_mismatch", "select_run", "sort_records",
]  # fmt: skip


RECORD_KEYS = ("run", "seed", "episode", "frame", "steps", "return", "lost", "caught", "num_cells", "splits")
"""The keys of the episode records of :meth:`~torchrl_stereonav.training.OnlineTrainer.run`."""
_RECORD_DTYPES = {"seed": torch.uint64, "return": torch.float64, "caught": torch.bool}  # the others: int64
_LOGGED = (("steps", "train/episode_steps"), ("return", "train/episode_return"), ("lost", "train/lost"),
           ("num_cells", "map/num_cells"), ("splits", "map/splits"))  # fmt: skip


def empty_records() -> TensorDict:
    """No episode records: a TensorDict of batch ``[0]`` with every key of :data:`RECORD_KEYS`."""
    return TensorDict({key: torch.zeros(0, dtype=_RECORD_DTYPES.get(key, torch.int64)) for key in RECORD_KEYS},
                      batch_size=[0])  # fmt: skip


def records_from_rows(rows: np.ndarray, seeds: np.ndarray) -> TensorDict:
    """Episode records of the kernels' record rows (:data:`~torchrl_stereonav.core.loop.RECORD_FIELDS`,
    float64 with exact ints), one column per key of :data:`RECORD_KEYS`; ``seeds[run]`` is
    each run's seed (uint64)."""
    column = {name: rows[:, k] for k, name in enumerate(fused_loop.RECORD_FIELDS)}
    run = column["run"].astype(np.int64)
    data = {key: torch.from_numpy(column[key].astype(np.int64)) for key in RECORD_KEYS if key not in _RECORD_DTYPES}
    data["run"] = torch.from_numpy(run)
    data["seed"] = torch.from_numpy(seeds[run])
    data["return"] = torch.from_numpy(column["return"].copy())
    data["caught"] = torch.from_numpy(column["caught"] != 0)
    return TensorDict({key: data[key] for key in RECORD_KEYS}, batch_size=[rows.shape[0]])


def cat_records(parts: list[TensorDict]) -> TensorDict:
    """The records of ``parts`` one after another (:func:`empty_records` for none)."""
    parts = [part for part in parts if part.numel()]
    if not parts:
        return empty_records()
    return parts[0] if len(parts) == 1 else torch.cat(parts)


def sort_records(records: TensorDict) -> TensorDict:
    """``records`` by run, then episode (what a recipe's records and checkpoints hold: one
    order however the runs were stepped), in place: one column at a time, so sorting
    takes one column's memory more, not a second copy of the records."""
    order = np.lexsort((records["episode"].numpy(), records["run"].numpy()))
    if not (order == np.arange(order.shape[0])).all():
        index = torch.from_numpy(order)
        for key in RECORD_KEYS:
            column = records.get(key)
            column.copy_(column[index])
    return records


def records_to_tensors(records: TensorDict) -> dict[str, torch.Tensor]:
    """Episode records as a plain dict of one tensor per key (:data:`RECORD_KEYS`), how
    checkpoints hold them (``torch.load(weights_only=True)`` reads it back);
    :func:`records_from_tensors` is the exact inverse.

    Examples:
        >>> records = records_from_tensors({key: torch.tensor([v], dtype=_RECORD_DTYPES.get(key, torch.int64))
        ...     for key, v in zip(RECORD_KEYS, (0, 2**64 - 1, 1, 7, 7, 1000.0, 0, True, 70, 0))})
        >>> records_to_tensors(records)["seed"].tolist()
        [18446744073709551615]
    """
    return {key: records.get(key) for key in RECORD_KEYS}


def records_from_tensors(columns: dict) -> TensorDict:
    """The episode records (a TensorDict of batch ``[n]``) of :func:`records_to_tensors`'s columns.

    Raises:
        ValueError: naming the key, unless ``columns`` holds a 1-d tensor of the right
            dtype for every key of :data:`RECORD_KEYS`, all of one length.
    """
    if not isinstance(columns, dict):
        raise ValueError(f"records must be a dict of tensors {RECORD_KEYS}, got {type(columns).__name__}")
    length = None
    for key in RECORD_KEYS:
        value, dtype = columns.get(key), _RECORD_DTYPES.get(key, torch.int64)
        if not isinstance(value, torch.Tensor) or value.dtype != dtype or value.dim() != 1:
            raise ValueError(f"records[{key!r}] must be a 1-d {dtype} tensor, got {_describe(value)}")
        if length is not None and value.shape[0] != length:
            raise ValueError(f"records[{key!r}] has {value.shape[0]} rows, records[{RECORD_KEYS[0]!r}] {length}")
        length = value.shape[0]
    return TensorDict({key: columns[key] for key in RECORD_KEYS}, batch_size=[length])


def _describe(value: Any) -> str:
    if isinstance(value, torch.Tensor):
        return f"a {value.dtype} tensor of shape {list(value.shape)}"
    return repr(value) if value is None else type(value).__name__


def log_records(logger: Any, records: TensorDict, *, runs: bool) -> None:
    """Logs episode records as the trainer does while it learns: ``train/episode_steps``,
    ``train/episode_return``, ``train/lost``, ``map/num_cells`` and ``map/splits`` against
    the run's frame count, prefixed ``seed{s}/`` when ``runs`` (a trainer of batch ``[R, B]``).
    A resumed recipe replays its checkpointed records with it.

    Each scalar's points go in the records' order. A logger with a ``log_scalars(name,
    steps, values)`` method (:class:`~torchrl_stereonav.loggers.BufferedCSVLogger`) gets
    each name's points in one call; any other TorchRL logger one ``log_scalar`` a point."""
    if not records.numel():
        return
    frames = records["frame"].numpy()
    if runs:  # each seed's rows, in the records' order (a stable sort keeps it)
        seeds = records["seed"].numpy()
        order = np.argsort(seeds, kind="stable")
        kept, first = np.unique(seeds[order], return_index=True)
        groups = [(f"seed{seed}/", rows) for seed, rows in zip(kept.tolist(), np.split(order, first[1:]))]
        groups.sort(key=lambda group: group[1][0])  # names in the order their first point came
    else:
        groups = [("", np.arange(frames.shape[0]))]
    many = getattr(logger, "log_scalars", None)
    columns = {key: records[key].numpy().astype(np.float64) for key, _ in _LOGGED}
    for prefix, rows in groups:
        steps = frames[rows].tolist()
        for key, name in _LOGGED:
            values = columns[key][rows].tolist()
            if many is not None:
                many(prefix + name, steps, values)
            else:
                for step, value in zip(steps, values):
                    logger.log_scalar(prefix + name, value, step=step)


def select_run(state: dict, run: int) -> dict:
    """One run's checkpoint out of the :meth:`~torchrl_stereonav.training.OnlineTrainer.state_dict` of R runs (batch ``[R, B]``).

    Every per-run tensor is sliced to the run: ``[R, ...]`` ones to ``[1, ...]`` and
    per-robot rows to the run's B rows; the learner and the trigger slice their own
    state (:meth:`~torchrl_stereonav.tabular.WatkinsQLambda.select_run_state`: traces
    shifted to the run's own table; :meth:`~torchrl_stereonav.statemap.SplitTrigger.select_run_state`).
    The state of R runs is computed once and sliced as often as needed.
    A trainer without runs (batch ``()`` or ``[B]``) has run 0 only: its state itself.
    """
    runs, b = state["batch_size"] if len(state["batch_size"]) == 2 else (1, None)
    if isinstance(run, bool) or not isinstance(run, int) or not 0 <= run < runs:
        raise ValueError(f"run must be an int in [0, {runs - 1}], got {run!r}")
    if b is None:
        return state
    one, rows = slice(run, run + 1), slice(run * b, (run + 1) * b)

    def leading(value):  # the run's slice of every [R, ...] tensor of a nested dict
        if isinstance(value, dict):
            return {k: leading(v) for k, v in value.items()}
        if isinstance(value, torch.Tensor) and value.dim() and value.shape[0] == runs:
            return value[one].clone()
        return value

    table_size = state["q"]["table"][0].numel()
    learner = WatkinsQLambda.select_run_state(state["learner"], run, b, table_size)
    trigger = SplitTrigger.select_run_state(state["trigger"], run, runs, b)
    return {
        **state,
        "batch_size": [1, b],
        "seeds": [state["seeds"][run]],
        "transform": leading(state["transform"]),
        "q": leading(state["q"]),
        "learner": learner,
        "trigger": trigger,
        "exploration": leading(state["exploration"]),
        "env": leading(state["env"]),
        "td": leading(state["td"]),
        "counters": leading(state["counters"]),
        "episode": {k: v[rows].clone() for k, v in state["episode"].items()},
    }


def runs_mismatch(state: dict, first: dict) -> tuple[str, Any, Any] | None:
    """Why the trainer state ``state`` cannot join ``first`` in :func:`concat_runs`, or None:
    ``("batch_size", its batch size, None)`` when it is not a state of runs (batch ``[R, B]``),
    ``(key, its value, first's)`` for the first of ``format``, ``agent`` and ``env_config``
    that differs, and ``("B", its B, first's)`` for another robot count.

    Examples:
        >>> runs_mismatch({"batch_size": [2, 1], "agent": {"lam": 0.8}}, {"batch_size": [1, 1], "agent": {"lam": 0.8}})
        >>> runs_mismatch({"batch_size": [2, 3]}, {"batch_size": [1, 1]})
        ('B', 3, 1)
    """
    size = state.get("batch_size")
    if not isinstance(size, list) or len(size) != 2:
        return "batch_size", size, None
    for key in ("format", "agent", "env_config"):
        if state.get(key) != first.get(key):
            return key, state.get(key), first.get(key)
    if size[1] != first["batch_size"][1]:
        return "B", size[1], first["batch_size"][1]
    return None


def concat_runs(states: list[dict]) -> dict:
    """The :meth:`~torchrl_stereonav.training.OnlineTrainer.state_dict` of the runs of ``states``, one after another.

    The inverse of :func:`select_run`: ``concat_runs([select_run(state, r) for r in
    range(R)])`` equals ``state``. Each state is a trainer of runs (batch ``[R_i, B]``,
    the same agent, env config and ``B``); the result is that of a trainer of batch
    ``[sum R_i, B]`` and the seeds in the same order, which loads into such a trainer
    and continues every run exactly as it would have gone on alone.

    Examples:
        >>> from torchrl_stereonav import StereoNavEnv
        >>> from torchrl_stereonav.training import OnlineTrainer
        >>> batch = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[3, 4]))
        >>> _ = batch.run(episodes=1)
        >>> state = batch.state_dict()
        >>> joined = concat_runs([select_run(state, 1), select_run(state, 0)])
        >>> joined["seeds"], joined["batch_size"]
        ([4, 3], [2, 1])
        >>> swapped = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[4, 3]))
        >>> swapped.load_state_dict(joined)
        >>> torch.equal(swapped.q.values[0], batch.q.values[1])
        True
    """
    if not isinstance(states, (list, tuple)) or not states or not all(isinstance(s, dict) for s in states):
        raise ValueError("states must be a non-empty list of OnlineTrainer state dicts")
    first = states[0]
    for state in states:
        problem = runs_mismatch(state, first)
        if problem is not None and problem[0] in ("batch_size", "B"):
            raise ValueError(f"states must be of runs with one B (batch [R, B]), got {state.get('batch_size')}")
        if problem is not None:
            raise ValueError(f"states differ in {problem[0]!r}: {problem[1]!r} vs {problem[2]!r}")
    if len(states) == 1:
        return states[0]
    b = first["batch_size"][1]
    runs = [s["batch_size"][0] for s in states]
    table_size = first["q"]["table"][0].numel()

    def cat(values, dim=0):  # dicts (nested) of tensors, run-major along ``dim``
        if isinstance(values[0], dict):
            return {k: cat([v[k] for v in values], dim) for k in values[0]}
        return torch.cat(values, dim)

    learner = WatkinsQLambda.concat_run_states([s["learner"] for s in states], runs, b, table_size,
                                               first["q"]["table"].dtype)  # fmt: skip
    trigger = SplitTrigger.concat_run_states([s["trigger"] for s in states], runs, b)
    env = cat([s["env"] for s in states])
    return {
        **first,
        "batch_size": [sum(runs), b],
        "seeds": [seed for s in states for seed in s["seeds"]],
        "transform": cat([s["transform"] for s in states]),
        "q": cat([s["q"] for s in states]),
        "learner": learner,
        "trigger": trigger,
        "exploration": cat([s["exploration"] for s in states]),
        "env": env,
        "td": cat([s["td"] for s in states]),
        "counters": cat([s["counters"] for s in states]),
        "episode": cat([s["episode"] for s in states]),
    }
