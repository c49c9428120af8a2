"""Independent random streams, one per run, read in blocks.

Runs are a batch dimension (see :class:`~torchrl_stereonav.training.OnlineTrainer`):
one tensor program steps R runs, and run ``r`` must draw exactly the numbers it
would draw alone. A single ``torch.Generator`` cannot give that (its numbers
would be dealt out across the batch), and R generator calls per step would cost
R dispatches. :class:`RunStreams` keeps one generator per run and a block of
its future draws: a read takes the next ``count`` numbers of every run with one
gather, and a run's block is refilled from its own generator when it runs out.
A run's numbers are therefore its generator's sequence in order, whatever the
other runs do, and a run that does not read (``active`` False) does not advance.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

__all__ = ["RunStreams", "derive_seed"]

_BLOCK = 4096


def derive_seed(seed: int, purpose: int) -> int:
    """An independent 63-bit seed for ``purpose`` of a run seeded ``seed``.

    NumPy's ``SeedSequence`` mixes ``(seed, purpose)``, so streams for different
    purposes (starts, exploration, greedy tests) of one run, or of neighbouring
    seeds, are not correlated.

    Examples:
        >>> derive_seed(0, 1) == derive_seed(0, 1) != derive_seed(1, 1)
        True
    """
    for name, value in (("seed", seed), ("purpose", purpose)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    state = np.random.SeedSequence([seed, purpose]).generate_state(1, dtype=np.uint64)[0]
    return int(state) >> 1


class RunStreams:
    """One uniform ``[0, 1)`` float32 stream per run.

    Args:
        generators: one ``torch.Generator`` per run (all on one device), or
        seeds: ints to seed one fresh generator each.

    Keyword Args:
        device: of the generators made from ``seeds`` and of the numbers.
        block: numbers drawn per refill.

    Examples:
        >>> streams = RunStreams(seeds=[3, 4])
        >>> alone = RunStreams(seeds=[4])
        >>> torch.equal(streams.uniform(5)[1], alone.uniform(5)[0])
        True
        >>> first = streams.uniform(2, active=torch.tensor([False, True]))
        >>> torch.equal(streams.uniform(2)[1], alone.uniform(4)[0, 2:])
        True
    """

    def __init__(
        self,
        generators: Sequence[torch.Generator] | None = None,
        *,
        seeds: Sequence[int] | None = None,
        device: torch.device | str | None = None,
        block: int = _BLOCK,
    ) -> None:
        if (generators is None) == (seeds is None):
            raise ValueError("give exactly one of generators or seeds")
        if seeds is not None:
            seeds = list(seeds)
            if not seeds or any(isinstance(s, bool) or not isinstance(s, int) for s in seeds):
                raise ValueError(f"seeds must be a non-empty sequence of ints, got {seeds!r}")
            device = torch.device(device if device is not None else "cpu")
            generators = [torch.Generator(device).manual_seed(s) for s in seeds]
        generators = list(generators)
        if not generators or not all(isinstance(g, torch.Generator) for g in generators):
            raise ValueError("generators must be a non-empty sequence of torch.Generator")
        if len({g.device for g in generators}) != 1:
            raise ValueError("all generators of a RunStreams must live on one device")
        if isinstance(block, bool) or not isinstance(block, int) or block < 1:
            raise ValueError(f"block must be a positive int, got {block!r}")
        self.generators, self.block = generators, block
        self.device = generators[0].device
        self.buffer = torch.empty(len(generators), 0, dtype=torch.float32, device=self.device)
        self.cursor = torch.zeros(len(generators), dtype=torch.int64)
        self._common: int | None = 0  # the read position while every run reads in step

    @property
    def runs(self) -> int:
        return len(self.generators)

    # A torch.Generator cannot be pickled: the streams travel as their state (so a
    # policy holding them can be sent to TorchRL's collector workers, or deep-copied).
    # The state goes as NumPy arrays: pickled by value (torch's multiprocessing pickler would
    # pass tensors as shared-memory handles, which fails for an empty block in spawned workers).
    def __getstate__(self) -> dict:
        state = {k: v.cpu().numpy() for k, v in self.state_dict().items()}
        return {"device": str(self.device), "block": self.block, "state": state}

    def __setstate__(self, saved: dict) -> None:
        state = {k: torch.from_numpy(v.copy()) for k, v in saved["state"].items()}
        generators = [torch.Generator(saved["device"]) for _ in range(state["generators"].shape[0])]
        self.__init__(generators, block=saved["block"])
        self.load_state_dict(state)

    def reseed(self, seeds: Sequence[int]) -> None:
        """Starts every run's stream afresh from ``seeds`` (one per run)."""
        seeds = list(seeds)
        if len(seeds) != self.runs or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            raise ValueError(f"seeds must be {self.runs} ints >= 0 (one per run), got {seeds!r}")
        for generator, seed in zip(self.generators, seeds):
            generator.manual_seed(seed)
        self.buffer = torch.empty(self.runs, 0, dtype=torch.float32, device=self.device)
        self.cursor = torch.zeros(self.runs, dtype=torch.int64)
        self._common = 0

    def uniform(self, count: int, active: torch.Tensor | None = None) -> torch.Tensor:
        """The next ``count`` numbers of every run, ``[runs, count]``.

        Runs where ``active`` (bool ``[runs]``) is False get numbers too (their next
        ones, for shape's sake) but do not advance.
        """
        width = self.buffer.shape[1]
        if active is None:
            # The common case: every run reads at the same place (``_common``), a slice.
            if self._common is not None and self._common + count <= width:
                start = self._common
                self._common += count
                return self.buffer[:, start : start + count]
            active = torch.ones(self.runs, dtype=torch.bool)
        self._sync()
        active = active.reshape(self.runs).cpu()
        short = ((self.cursor + count > width) & active).nonzero().flatten().tolist()
        if count > width or short:
            self._refill(short if count <= width else list(range(self.runs)), max(count, self.block))
        # Active runs read within their block; a run that does not read may be short of
        # numbers (its block is refilled when it reads again): clamp, its values are unused.
        index = (self.cursor.unsqueeze(1) + torch.arange(count)).clamp_max(self.buffer.shape[1] - 1)
        values = self.buffer.gather(1, index.to(self.device))
        self.cursor += torch.where(active, count, 0)
        first = int(self.cursor[0])
        self._common = first if bool((self.cursor == first).all()) else None
        return values

    def _sync(self) -> None:
        """Writes the shared read position back to the per-run cursors."""
        if self._common is not None:
            self.cursor.fill_(self._common)

    def _refill(self, runs: list[int], width: int) -> None:
        """Rows of ``runs`` start over at 0 with their unread numbers, then fresh ones;
        the block widens to ``width`` for every run if it must."""
        # A new tensor, never an in-place write: numbers already handed out may be views.
        old, old_width = self.buffer, self.buffer.shape[1]
        width = max(width, old_width)
        buffer = torch.zeros(self.runs, width, dtype=torch.float32, device=self.device)
        buffer[:, :old_width] = old
        for r in runs:
            c = int(self.cursor[r])
            unread = old[r, c:]
            fresh = torch.rand(width - unread.numel(), generator=self.generators[r], device=self.device)
            buffer[r] = torch.cat((unread, fresh))
            self.cursor[r] = 0
        self.buffer = buffer

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Generator states, blocks and cursors (tensors only)."""
        self._sync()
        return {
            "generators": torch.stack([g.get_state() for g in self.generators]),
            "buffer": self.buffer.cpu().clone(),
            "cursor": self.cursor.clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict` (same number of runs)."""
        generators, buffer, cursor = (state.get(k) for k in ("generators", "buffer", "cursor"))
        if not (isinstance(generators, torch.Tensor) and generators.dtype == torch.uint8
                and generators.dim() == 2 and generators.shape[0] == self.runs):  # fmt: skip
            raise ValueError(f"RunStreams state needs 'generators' uint8 [{self.runs}, n]")
        if not (isinstance(buffer, torch.Tensor) and buffer.dtype == torch.float32
                and buffer.dim() == 2 and buffer.shape[0] == self.runs):  # fmt: skip
            raise ValueError(f"RunStreams state needs 'buffer' float32 [{self.runs}, n]")
        if not (isinstance(cursor, torch.Tensor) and cursor.dtype == torch.int64 and cursor.shape == (self.runs,)
                and bool(((cursor >= 0) & (cursor <= buffer.shape[1])).all())):  # fmt: skip
            raise ValueError(f"RunStreams state needs 'cursor' int64 [{self.runs}] within the buffer")
        for generator, value in zip(self.generators, generators):
            generator.set_state(value.clone())
        self.buffer = buffer.clone().to(self.device)
        self.cursor = cursor.clone()
        first = int(cursor[0])
        self._common = first if bool((cursor == first).all()) else None
