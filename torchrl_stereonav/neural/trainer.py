"""What every stacked-seed network learner shares: the ``[seeds, robots]`` env, the seeds'
random streams, the collection loop, the records and the resume checkpoints.

A learner subclasses :class:`StackedTrainer` with its ``act`` (the actions of a step, from its
seeds' streams) and its ``learn`` (a ``[N, B, T]`` batch of transitions in, each seed's loss
out), its ``_state`` / ``_load_state`` (networks, optimizer, replay) and, where it reads
them, the stored keys and streams.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np
import torch
import tyro
from tensordict import TensorDict

from torchrl_stereonav._checks import check_tensor, checked_device
from torchrl_stereonav.config import check_choice, check_int, check_real, check_seeds
from torchrl_stereonav.core.rng import stream_keys, uniforms
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig, StereoNavEnv

__all__ = ["OBSERVATIONS", "StackedTrainer", "check_learner", "learning_task", "replace_fields"]

OBSERVATIONS = ("features", "pixels")
"""What a stacked learner's networks read: ``features``, the env's float ``observation``
(x_left, d'); ``pixels``, the env's network-resolution images (``StereoNavConfig.pixel_block``)."""

FORMAT = 2
"""The checkpoint format of :meth:`StackedTrainer.state_dict`."""


BUDGET = tyro.conf.arg(prefix_name=False)
"""How a learner config's ``frames`` shows on the command line: ``--frames``, the budget's
one name in every recipe, not ``--dqn.frames`` (``Annotated[int, BUDGET]``)."""


def check_learner(config, *counts: str) -> None:
    """The checks every stacked learner's config shares: its ``observation``, the positive
    ``frames``, ``envs``, ``frames_per_batch`` (a multiple of ``envs``) and ``counts``, ``lr`` and
    ``max_grad_norm`` where the config has them, ``gamma``, ``activation`` and ``hidden``; each
    error names its field."""
    from torchrl_stereonav.neural.stacked import ACTIVATIONS

    check_choice("observation", config.observation, OBSERVATIONS)
    for name in ("frames", "envs", "frames_per_batch", *counts):
        check_int(name, getattr(config, name), 1)
    if config.frames_per_batch % config.envs:
        raise ValueError(f"frames_per_batch must be a multiple of envs ({config.envs}), got {config.frames_per_batch}")
    if hasattr(config, "lr"):  # (Q(lambda) names its step size alpha and checks it itself)
        check_real("lr", config.lr, 0.0, 1.0, open_low=True)
    check_real("gamma", config.gamma, 0.0, 1.0)
    if getattr(config, "max_grad_norm", None) is not None:
        check_real("max_grad_norm", config.max_grad_norm, 0.0, float("inf"), open_low=True)
    check_choice("activation", config.activation, tuple(ACTIVATIONS))
    if not isinstance(config.hidden, tuple) or not config.hidden:
        raise ValueError(f"hidden must be a non-empty tuple of widths, got {config.hidden!r}")
    for width in config.hidden:
        check_int("hidden", width, 1)


def replace_fields(self, **changes):
    """A frozen config's ``replace``: a copy with some fields changed; unknown names raise ``TypeError``."""
    allowed = {f.name for f in dataclasses.fields(self)}
    unknown = sorted(set(changes) - allowed)
    if unknown:
        raise TypeError(f"unknown {type(self).__name__} field(s) {unknown}; allowed: {sorted(allowed)}")
    return dataclasses.replace(self, **changes)


def learning_task(config: StereoNavConfig) -> StereoNavConfig:
    """The task as a network learner steps it: the float ``observation``, the rewards over
    ``catch_reward`` (a catch +1, a lost step ``lost_reward / catch_reward``), no column
    features and no full images (``pixel_block`` pixels stay)."""
    scale = 1.0 / config.catch_reward
    return config.replace(column_features=False, from_pixels=False, float_observation=True, catch_reward=1.0,
                          lost_reward=config.lost_reward * scale)  # fmt: skip


class StackedTrainer:
    """The shared part of the stacked-seed learners (module docstring).

    Args:
        env_config: the task (its rewards are scaled by :func:`learning_task`).
        config: the learner's config, an instance of the subclass's ``config_class`` with
            ``frames``, ``envs`` and ``frames_per_batch``.

    Keyword Args:
        seeds: the runs; seed ``s`` keys its env stream and the learner's streams.
        device: where the env's outputs and the learner live.
    """

    config_class: type = object
    streams: dict[str, int] = {}
    """The learner's random streams: name -> stream number of :mod:`~torchrl_stereonav.core.rng`."""
    stored_keys: tuple = ()
    """The entries of a step that :meth:`learn` reads (``[N, B, T]`` batches)."""

    def __init__(self, env_config: StereoNavConfig, config: Any, *, seeds: Sequence[int],
                 device: torch.device | str = "cpu") -> None:  # fmt: skip
        if not isinstance(env_config, StereoNavConfig):
            raise TypeError(f"env_config must be a StereoNavConfig, got {type(env_config).__name__}")
        if not isinstance(config, self.config_class):
            raise TypeError(f"config must be a {self.config_class.__name__}, got {type(config).__name__}")
        self.seeds = check_seeds("seeds", tuple(seeds))
        self.device = checked_device(device)
        self.config = config
        self.env_config = learning_task(env_config)
        if config.observation == "pixels" and env_config.pixel_block is None:
            raise ValueError("observation 'pixels' reads the env's network-resolution images: give the env a "
                             "pixel_block, e.g. (240, 4) (--env.pixel_block 240 4)")  # fmt: skip
        n = len(self.seeds)
        self.env = StereoNavEnv(self.env_config, batch_size=[n, config.envs], seed=list(self.seeds), device=self.device)
        self._keys = {name: stream_keys(self.seeds, stream) for name, stream in self.streams.items()}
        self._counters = {name: np.zeros(n, dtype=np.int64) for name in self.streams}
        self._seed_index = torch.arange(n).unsqueeze(-1)
        self.frames = 0  # per seed
        self.updates = 0
        self._pending: TensorDict | None = None
        self._records: dict[str, list] = {"frames": [], "catches": [], "loss": []}
        self.observation_key = "pixels" if config.observation == "pixels" else "observation"
        self.observation_shape = tuple(self.env.observation_spec[self.observation_key].shape[2:])
        self.stored_keys = tuple(self.observation_key if key == "observation" else
                                 ("next", self.observation_key) if key == ("next", "observation") else key
                                 for key in self.stored_keys)  # fmt: skip

    def network(self, out_features: int, seeds: Sequence[int], **layers) -> Any:
        """A :class:`~torchrl_stereonav.neural.StackedMLP` on this trainer's observation, one per
        seed of ``seeds``: on the float observation, or on the images'
        :class:`~torchrl_stereonav.neural.stacked.ColumnProfile`."""
        from torchrl_stereonav.neural.stacked import ColumnProfile, ProfileMLP, StackedMLP

        if self.observation_key == "observation":
            return StackedMLP(2, out_features, seeds=seeds, device=self.device, **layers)
        width = self.observation_shape[-1]
        mlp = StackedMLP(2 * width + 2, out_features, seeds=seeds, device=self.device, **layers)
        return ProfileMLP(ColumnProfile(self.env_config.background, self.env_config.foreground), mlp)

    @property
    def num_seeds(self) -> int:
        return len(self.seeds)

    def annealed(self, value: float) -> float:
        """``value`` scaled down linearly over the budget: itself during the first batch, falling
        to ``value / batches`` in the last (``config.frames``; a learner's ``anneal`` option)."""
        cfg = self.config
        return value * (1.0 - min(1.0, (self.frames - cfg.frames_per_batch) / cfg.frames))

    def draw(self, stream: str, count: int) -> np.ndarray:
        """The next ``count`` numbers of every seed's ``stream``: float64 ``[N, count]`` in [0, 1)."""
        return uniforms(self._keys[stream], self._counters[stream], count)

    # ------------------------------------------------------------------ the learner's part
    def act(self, tensordict: TensorDict) -> TensorDict:  # pragma: no cover - abstract
        raise NotImplementedError

    def learn(self, chunk: TensorDict) -> torch.Tensor | None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _state(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def _load_state(self, state: dict) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------------ the loop
    def run(self, frames: int | None = None, *, progress: bool = False, logger: Any | None = None,
            stop: Any | None = None) -> dict[str, torch.Tensor]:  # fmt: skip
        """Trains until ``frames`` steps per seed (default: the config's; whole batches of
        ``frames_per_batch``), a batch at a time: ``frames_per_batch / envs`` steps of
        :meth:`act` and TorchRL's ``step_and_maybe_reset``, then :meth:`learn` on the batch.

        ``stop`` (a callable of no argument) is asked after every batch; when it returns
        True the run stops there, resumable from :meth:`state_dict`. Logs every batch to
        ``logger`` (:meth:`log_records`) against the frames per seed.

        Returns:
            :attr:`records`: ``frames`` ``[K]`` (per seed, after each batch), ``catches``
            and ``loss`` ``[K, N]`` (each seed's catches in the batch, its mean loss; NaN
            before the first update).
        """
        from tqdm import tqdm

        cfg = self.config
        total = cfg.frames if frames is None else frames
        check_int("frames", total, 0)
        steps = cfg.frames_per_batch // cfg.envs
        bar = tqdm(total=total, initial=min(self.frames, total), disable=not progress, desc="frames per seed")
        if self._pending is None:
            self._pending = self.env.reset()
        td = self._pending
        while self.frames < total:
            chunk = []
            for _ in range(steps):
                td, following = self.env.step_and_maybe_reset(self.act(td))
                chunk.append(td.select(*self.stored_keys))
                td = following
                self.frames += cfg.envs
            self._pending = td
            chunk = torch.stack(chunk, dim=-1)  # [N, B, T]
            catches = chunk.get(("next", "terminated")).reshape(self.num_seeds, -1).sum(-1)
            loss = self.learn(chunk)
            self._records["frames"].append(self.frames)
            self._records["catches"].append(catches.cpu())
            self._records["loss"].append(torch.full((self.num_seeds,), math.nan) if loss is None else loss.float().cpu())
            bar.update(min(self.frames, total) - bar.n)
            if logger is not None:
                self.log_records(logger, start=len(self._records["frames"]) - 1)
            if stop is not None and stop():
                break
        bar.close()
        return self.records

    def log_records(self, logger: Any, start: int = 0) -> None:
        """Logs the batches from ``start`` on (all: a resumed run's replay) as :meth:`run` does:
        ``train/catches`` (mean over seeds, per batch) and ``train/loss`` (mean over seeds,
        from the first update on), against the frames per seed."""
        records = self._records
        for frames, catches, loss in zip(records["frames"][start:], records["catches"][start:], records["loss"][start:]):
            logger.log_scalar("train/catches", float(catches.float().mean()), step=frames)
            if not math.isnan(float(loss.mean())):
                logger.log_scalar("train/loss", float(loss.mean()), step=frames)

    @property
    def records(self) -> dict[str, torch.Tensor]:
        """What :meth:`run` returns, for everything trained so far."""
        n, records = self.num_seeds, self._records
        return {
            "frames": torch.tensor(records["frames"], dtype=torch.int64),
            "catches": torch.stack(records["catches"]) if records["catches"] else torch.zeros(0, n, dtype=torch.int64),
            "loss": torch.stack(records["loss"]) if records["loss"] else torch.zeros(0, n),
        }  # fmt: skip

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything that decides the run's future, as tensors and plain numbers (safe for
        ``torch.load(weights_only=True)``): the learner's state, the streams, the env and the
        pending step, the records."""
        return {
            "format": FORMAT,
            "learner": type(self).__name__,
            "seeds": list(self.seeds),
            "config": _fields(self.config),
            "env_config": _fields(self.env_config),
            "frames": self.frames,
            "updates": self.updates,
            "counters": {name: torch.from_numpy(c.copy()) for name, c in self._counters.items()},
            "env": self.env.sim_state() if self._pending is not None else None,
            "pending": self._pending.cpu().to_dict() if self._pending is not None else None,
            "records": dict(self.records),
            **self._state(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict` of a trainer of the same kind, seeds and configs; a
        mismatch is refused, naming the entry, before anything changes."""
        where = f"{type(self).__name__}"
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"corrupted or mismatched checkpoint: {where} format must be {FORMAT}")
        for name, mine in (("learner", type(self).__name__), ("seeds", list(self.seeds)),
                           ("config", _fields(self.config)), ("env_config", _fields(self.env_config))):  # fmt: skip
            if state.get(name) != mine:
                raise ValueError(f"corrupted or mismatched checkpoint: {where} {name!r} is {state.get(name)!r}, "
                                 f"this trainer's is {mine!r}")  # fmt: skip
        n = self.num_seeds
        for name in self.streams:
            check_tensor(where, f"counters.{name}", state["counters"].get(name), dtype=torch.int64, shape=[n], low=0)
        records = state["records"]
        k = check_tensor(where, "records.frames", records.get("frames"), dtype=torch.int64, shape=[None], low=0).shape[0]
        check_tensor(where, "records.catches", records.get("catches"), dtype=torch.int64, shape=[k, n], low=0)
        check_tensor(where, "records.loss", records.get("loss"), dtype=torch.float32, shape=[k, n])
        self._load_state(state)
        self.frames, self.updates = int(state["frames"]), int(state["updates"])
        for name in self.streams:
            self._counters[name][:] = state["counters"][name].numpy()
        if state["env"] is not None:
            self.env.load_sim_state(state["env"])
            self._pending = TensorDict.from_dict(state["pending"], batch_dims=2).to(self.device)
        self._records = {"frames": records["frames"].tolist(), "catches": list(records["catches"].unbind(0)),
                         "loss": list(records["loss"].unbind(0))}  # fmt: skip


def _fields(config) -> dict:
    return {f.name: (list(v) if isinstance(v := getattr(config, f.name), tuple) else v)
            for f in dataclasses.fields(config) if f.init}  # fmt: skip


def _to_cpu(value):
    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, dict):
        return {k: _to_cpu(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_to_cpu(v) for v in value]
    return value
