"""The paper's hybrid state map (section 2.3): partition, lookup and experience lists.

Physical states are the integer pairs ``(x_left, d')`` of eq. 7. They live on a
*physical grid*, the paper's "largest possibly defined conceptual state space":
``x_left`` in ``[0, image_width)`` and ``d'`` in ``[d_low, d_high]``. Cells
(conceptual states) are axis-aligned rectangles of that grid that partition it.
A dense ``[image_width, d_high - d_low + 1]`` table maps every physical state
to its cell, so a batched lookup is one gather, and a split rewrites a
rectangle of the table.

Static part
    ``x_left`` is cut uniformly into ``n_x`` segments (edges
    ``round(i * width / n_x)``); ``d'`` is cut logarithmically into ``n_d``
    regions by integer edges ``e_1 < ... < e_{n_d - 1}``: region 0 is
    ``d' < e_1`` (small negative values included), region ``k`` is
    ``e_k <= d' < e_{k+1}`` and the last is ``d' >= e_{n_d - 1}``. The default
    edges are the powers of two 1, 2, 4, 8, 16, 32 (``n_d = 7``), i.e. distances
    of about 5.5, 2.8, 1.4, 0.7, 0.35 and 0.17 m for the 6-cm target. A ``d'``
    outside the grid's ``[d_low, d_high]`` is looked up at the nearest grid row:
    the first and last regions extend to infinity, as the paper's do.

Experience lists
    Two boolean grids per action: ``fail[a, x, d]`` is set when action ``a``
    taken at physical state ``(x, d)`` received an instant negative reward,
    ``succeed`` otherwise. A cell's lists for action ``a`` are the grid points
    of that action inside the cell's rectangle, so they are bounded by the grid,
    never grow with the number of steps, and are partitioned by a split for
    free. :func:`~torchrl_stereonav.statemap.splitter.cut_box` decides the cuts.

Ids
    The first part of a split (lowest ``x``, then lowest ``d'``) keeps the
    parent's id; the other parts get the next free ids. Ids are therefore dense
    in ``[0, num_cells)``, cells not split keep their ids, and
    ``num_cells = initial + created``, up to the ``max_cells`` capacity; a split
    past it raises :class:`~torchrl_stereonav.statemap.MapFullError`.

Runs
    With ``runs=R`` the map holds R independent maps (one per training run):
    every buffer has a leading ``[R]`` dimension, inputs have a leading ``[R]``
    dimension (``[R, ..., 2]`` physical states), and a split names its run.
    With ``runs=None`` there is one map and inputs have any shape.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn

from torchrl_stereonav.config import PAPER
from torchrl_stereonav.core import as_array
from torchrl_stereonav.core import statemap as kernels
from torchrl_stereonav.core.arrays import MapArrays
from torchrl_stereonav.statemap.edges import log_edges, uniform_edges
from torchrl_stereonav.statemap.protocol import MapFullError, SplitResult

__all__ = ["D_RANGE", "HybridStateMap"]

D_RANGE = (-32, 127)
"""The default ``(d_low, d_high)`` rows of the physical grid (see :class:`HybridStateMap`)."""


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


def check_settings(n_x, n_d, *, runs, d_edges, image_width, d_range, num_actions, max_cells):
    """Validates a map's settings (without building it); returns ``(x_edges, d_edges)``."""
    _positive_int("image_width", image_width)
    _positive_int("num_actions", num_actions)
    if runs is not None:
        _positive_int("runs", runs)
    d_low, d_high = d_range
    if not (isinstance(d_low, int) and isinstance(d_high, int) and d_low < d_high):
        raise ValueError(f"d_range must be two ints (d_low < d_high), got {d_range!r}")
    x_edges = uniform_edges(image_width, n_x)
    d_edges = list(log_edges(n_d) if d_edges is None else d_edges)
    if len(d_edges) != n_d - 1 or any(not isinstance(e, int) for e in d_edges):
        raise ValueError(f"d_edges must be {n_d - 1} ints for n_d={n_d}, got {d_edges!r}")
    if any(b <= a for a, b in zip(d_edges, d_edges[1:])):
        raise ValueError(f"d_edges must increase strictly, got {d_edges!r}")
    if d_edges and not (d_low < d_edges[0] and d_edges[-1] <= d_high):
        raise ValueError(
            f"d_edges {d_edges} must lie inside d_range ({d_low}, {d_high}] so that every "
            "region holds at least one grid row"
        )
    initial = n_x * n_d
    if isinstance(max_cells, bool) or not isinstance(max_cells, int) or max_cells < initial:
        raise ValueError(f"max_cells must be an int >= n_x * n_d = {initial}, got {max_cells!r}")
    return x_edges, d_edges


_KERNEL_ARRAYS = ("table", "boxes", "parents", "cells", "fail", "succeed", "_counts")

class HybridStateMap(nn.Module):
    """Cells over the physical grid ``(x_left, d')``, one map per run.

    See the module docstring for the grid, the static cut, the experience lists
    and ids.

    Args:
        n_x: uniform ``x_left`` segments (paper: 10; Figure 7 also 320 and 3).
        n_d: logarithmic ``d'`` regions (paper: 7).

    Keyword Args:
        runs: ``None`` (one map, inputs of any shape) or R (R maps, inputs ``[R, ...]``).
        d_edges: explicit inner ``d'`` edges (``n_d - 1`` increasing ints); default
            :func:`log_edges` ``(n_d)``.
        image_width: the ``x_left`` range ``[0, image_width)`` (paper: 320).
        d_range: ``(d_low, d_high)``, the integer ``d'`` rows of the physical grid.
            Default ``(-32, 127)``: the 6-cm target's ``d'`` stays below ~47 px
            whenever it is visible, a 3-cm one below ~115 px.
        num_actions: actions with experience lists (paper: 5).
        max_cells: capacity of each run's map.

    Examples:
        >>> cells = HybridStateMap(10, 7)
        >>> cells.num_cells
        70
        >>> cells.lookup(torch.tensor([[0, 0], [319, 40], [45, 3]])).tolist()
        [0, 69, 9]
        >>> # Action 2 failed at x_left 40..47 but succeeded at 32..39, in cell 1*7+2.
        >>> phys = torch.tensor([[x, 3] for x in range(32, 48)])
        >>> cells.record(phys, torch.full((16,), 2), torch.arange(16) >= 8)
        >>> cells.split(9).children, cells.num_cells
        ((9, 70), 71)
        >>> cells.lookup(torch.tensor([[39, 3], [40, 3]])).tolist()
        [9, 70]
        >>> two = HybridStateMap(10, 7, runs=2)       # two runs: inputs [2, ...]
        >>> two.lookup(torch.tensor([[[45, 3]], [[45, 3]]])).tolist()
        [[9], [9]]
    """

    def __init__(
        self,
        n_x: int = PAPER.n_x,
        n_d: int = PAPER.n_d,
        *,
        runs: int | None = None,
        d_edges: Sequence[int] | None = None,
        image_width: int = 320,
        d_range: tuple[int, int] = D_RANGE,
        num_actions: int = 5,
        max_cells: int = PAPER.max_cells,
    ) -> None:
        super().__init__()
        x_edges, d_edges = check_settings(n_x, n_d, runs=runs, d_edges=d_edges, image_width=image_width,
                                          d_range=d_range, num_actions=num_actions, max_cells=max_cells)  # fmt: skip
        d_low, d_high = d_range
        initial = n_x * n_d
        self.runs = runs
        self.n_x, self.n_d = n_x, n_d
        self.image_width, self.d_low, self.d_high = image_width, d_low, d_high
        self.num_actions, self.max_cells = num_actions, max_cells
        self.x_edges, self.d_edges = x_edges, d_edges
        self.initial_cells = initial
        num_runs = runs if runs is not None else 1
        rows = d_high - d_low + 1
        grid_d = [0] + [e - d_low for e in d_edges] + [rows]
        boxes = torch.zeros(max_cells, 4, dtype=torch.int64)
        boxes[:initial] = torch.tensor(
            [(x_edges[i], x_edges[i + 1], grid_d[j], grid_d[j + 1]) for i in range(n_x) for j in range(n_d)],
            dtype=torch.int64,
        )
        table = torch.empty(image_width, rows, dtype=torch.int64)
        for cell, (x0, x1, d0, d1) in enumerate(boxes[:initial].tolist()):
            table[x0:x1, d0:d1] = cell
        self.register_buffer("table", table.expand(num_runs, -1, -1).clone())
        self.register_buffer("boxes", boxes.expand(num_runs, -1, -1).clone())
        self.register_buffer("parents", torch.full((num_runs, max_cells), -1, dtype=torch.int64))
        self.register_buffer("cells", torch.full((num_runs,), initial, dtype=torch.int64))
        grid = (num_runs, num_actions, image_width, rows)
        self.register_buffer("fail", torch.zeros(grid, dtype=torch.bool))
        self.register_buffer("succeed", torch.zeros(grid, dtype=torch.bool))
        # Speed only (not saved; rebuilt from the grids on load): per cell and action,
        # the number of fail points, succeed points and distinct points, so that a split
        # attempt on a cell with nothing to cut (the common case of a loop trigger) is
        # answered without looking at the grids. A batched record that enters the same
        # new point twice counts it twice: the counts are upper bounds whose zeros are
        # exact, so they never hide a possible cut (the grids decide when they pass).
        self.register_buffer(
            "_counts", torch.zeros(num_runs, max_cells, num_actions, 3, dtype=torch.int64), persistent=False
        )
        self._offsets: dict = {}  # cached run offsets of _run_offsets

    # ------------------------------------------------------------------ shape
    @property
    def num_runs(self) -> int:
        return self.table.shape[0]

    @property
    def num_cells(self) -> int | list[int]:
        """Cells of the map (``initial_cells`` + created); a list, one per run, with ``runs``."""
        counts = self.cells.tolist()
        return counts[0] if self.runs is None else counts

    def run_cells(self, run: int = 0) -> int:
        """Cells of one run's map."""
        return int(self.cells[run])

    def run_boxes(self, run: int = 0) -> torch.Tensor:
        """``[num_cells, 4]`` boxes of one run's cells."""
        return self.boxes[run, : self.run_cells(run)]

    def run_parents(self, run: int = 0) -> torch.Tensor:
        """``[num_cells]`` parent ids (-1: a static cell) of one run's cells."""
        return self.parents[run, : self.run_cells(run)]

    def _run_offsets(self, shape: torch.Size, stride: int) -> torch.Tensor | int:
        """Flat offsets ``run * stride`` broadcastable to ``shape`` (leading dim = runs)."""
        if self.runs is None:
            return 0
        if len(shape) == 0 or shape[0] != self.runs:
            raise ValueError(
                f"a map of {self.runs} runs takes inputs with a leading dimension of {self.runs}, "
                f"got shape {tuple(shape)}"
            )
        key = (len(shape), stride, self.table.device)
        offsets = self._offsets.get(key)
        if offsets is None:  # a handful of (rank, stride) pairs: build each once
            runs = torch.arange(self.runs, device=self.table.device) * stride
            offsets = self._offsets[key] = runs.view(self.runs, *([1] * (len(shape) - 1)))
        return offsets

    # ------------------------------------------------------------------ lookup
    @staticmethod
    def _check_states(physical_state) -> None:
        """The dtype and shape of physical states (an integer tensor ``[..., 2]``)."""
        if not isinstance(physical_state, torch.Tensor) or physical_state.dtype not in (
            torch.int64, torch.int32, torch.int16, torch.uint8,
        ):  # fmt: skip
            raise TypeError(
                "physical_state must be an integer tensor [..., 2] of (x_left, pseudo_disparity), "
                f"got {getattr(physical_state, 'dtype', type(physical_state).__name__)}"
            )
        if physical_state.shape[-1:] != (2,):
            raise ValueError(
                f"physical_state must have a last dimension of 2, got shape {tuple(physical_state.shape)}"
            )

    def _check_x_range(self, low: int, high: int) -> None:
        """Refuses ``x_left`` values (their least and greatest) outside the image's columns."""
        if low < 0 or high >= self.image_width:
            raise ValueError(f"x_left must lie in [0, {self.image_width - 1}], got values in [{low}, {high}]")

    def grid_index(self, physical_state: torch.Tensor, *, validate: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Grid coordinates ``(x, d' - d_low)`` of ``[..., 2]`` physical states.

        ``x_left`` must lie in ``[0, image_width)``; ``d'`` outside the grid rows is
        taken at the nearest row (the open-ended first and last ``d'`` regions).
        ``validate=False`` skips the dtype, shape and range checks, for states that
        were checked already (the split trigger's: the quantizer looked them up).
        """
        if validate:
            self._check_states(physical_state)
        physical_state = physical_state.to(self.table.device)
        x = physical_state[..., 0].long()
        if validate and x.numel():
            low, high = torch.aminmax(x)
            self._check_x_range(int(low), int(high))
        d = (physical_state[..., 1].long() - self.d_low).clamp(0, self.d_high - self.d_low)
        return x, d

    def arrays(self) -> MapArrays:
        """The kernels' :class:`~torchrl_stereonav.core.arrays.MapArrays`: NumPy views of the
        table, boxes, parents, cell counts, fail / succeed lists and their counts, and
        ``d_low`` (the map lives on the CPU)."""
        buffers = self._buffers  # (a dict lookup: nn.Module's attribute path costs more, every step)
        return MapArrays(*[buffers[name].numpy() for name in _KERNEL_ARRAYS], self.d_low)

    def _run_of_rows(self, shape: torch.Size) -> np.ndarray:
        """The run of every entry of ``shape`` (leading dim = runs), flat."""
        self._run_offsets(shape, 1)  # checks the leading dimension
        rows = torch.Size(shape).numel()
        if self.runs is None:
            return np.zeros(rows, dtype=np.int64)
        return np.repeat(np.arange(self.runs, dtype=np.int64), rows // self.runs)

    def lookup(self, physical_state: torch.Tensor) -> torch.Tensor:
        """Cell ids (int64, shape ``[...]``) of ``[..., 2]`` physical states (``[R, ..., 2]`` with runs)."""
        self._check_states(physical_state)
        shape = physical_state.shape[:-1]
        flat = as_array(physical_state, np.int64, -1, 2)
        if flat.shape[0]:
            self._check_x_range(int(flat[:, 0].min()), int(flat[:, 0].max()))
        cells = kernels.lookup_rows(self.table.numpy(), self._run_of_rows(shape), flat, self.d_low)
        return torch.from_numpy(cells).reshape(shape)

    # ------------------------------------------------------------------ experience
    def record(
        self,
        physical_state: torch.Tensor,
        action: torch.Tensor,
        failed: torch.Tensor,
        mask: torch.Tensor | None = None,
        cells: torch.Tensor | None = None,
        *,
        validate: bool = True,
    ) -> None:
        """Adds physical states to the fail or succeed list of their (cell, action).

        Args:
            physical_state: ``[..., 2]`` (``[R, ..., 2]`` with runs) where the actions were taken.
            action: ``[...]`` int actions in ``[0, num_actions)``.
            failed: ``[...]`` bool, True where the instant reward was negative.
            mask: ``[...]`` bool, optional: only these entries are recorded.
            cells: ``[...]`` their cell ids, if the caller has looked them up already.

        Keyword Args:
            validate: False skips the range checks of states and actions, for inputs
                checked already (the split trigger's: states the quantizer looked up,
                actions the env took). Out-of-range values then write wrong entries.
        """
        x, _ = self.grid_index(physical_state, validate=validate)
        action = torch.as_tensor(action).long()
        failed = torch.as_tensor(failed).bool()
        if action.numel() != x.numel() or failed.numel() != x.numel():
            raise ValueError(
                f"record needs one action and one failed flag per physical state, got "
                f"{x.numel()} states, {action.numel()} actions, {failed.numel()} flags"
            )
        if validate and action.numel():
            low, high = torch.aminmax(action)
            if int(low) < 0 or int(high) >= self.num_actions:
                raise ValueError(f"action must lie in [0, {self.num_actions - 1}]")
        rows = x.numel()
        keep = np.ones(rows, dtype=np.bool_) if mask is None else as_array(mask, np.bool_)
        grid = self.arrays()
        kernels.record_rows(grid.table, grid.fail, grid.succeed, grid.counts, self._run_of_rows(x.shape),
                            as_array(physical_state, np.int64, -1, 2), as_array(action, np.int64),
                            as_array(failed, np.bool_), keep, self.d_low)  # fmt: skip

    def _box(self, cell: int, run: int) -> tuple[int, int, int, int]:
        return tuple(self.boxes[run, cell].tolist())

    def experience(self, cell: int, run: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """``(fail, succeed)`` bool ``[num_actions, w, h]`` lists of one cell (views)."""
        x0, x1, d0, d1 = self._box(cell, run)
        return self.fail[run, :, x0:x1, d0:d1], self.succeed[run, :, x0:x1, d0:d1]

    def ambiguous_actions(self, cell: int, run: int = 0) -> torch.Tensor:
        """``[num_actions]`` bool: the action has both a fail and a succeed record in ``cell``."""
        fail, succeed = self.experience(cell, run)
        return fail.flatten(1).any(1) & succeed.flatten(1).any(1)

    # ------------------------------------------------------------------ splitting
    def may_split(self, cell: int, run: int = 0) -> bool:
        """False where :meth:`split` certainly finds nothing to cut: no action of the cell
        has its fail and succeed points at two or more distinct physical states (read
        from the per-cell counts, without touching the grids)."""
        return bool(kernels.may_split(self._counts.numpy(), int(run), int(cell)))

    def split(self, cell: int, run: int = 0, *, halve: bool = False) -> SplitResult:
        """Recursively splits ``cell`` of ``run`` by its experience lists
        (:func:`~torchrl_stereonav.statemap.splitter.cut_box`); with ``halve``, cuts it in two
        halves across its longer side instead (x in pixels against d' in values, x on a
        tie), whatever the lists hold: count-based adaptive splitting as in AdaQL, a
        baseline, not the paper. A one-by-one cell has nothing to halve.

        Returns:
            A :class:`SplitResult`; ``children == (cell,)`` when no cut helps.

        Raises:
            ValueError: for an unknown run or cell id.
            MapFullError: if the split would exceed ``max_cells`` (nothing changes).
        """
        run, cell = int(run), int(cell) if isinstance(cell, torch.Tensor) else cell
        if not 0 <= run < self.num_runs:
            raise ValueError(f"run must be in [0, {self.num_runs - 1}], got {run!r}")
        count = self.run_cells(run)
        if isinstance(cell, bool) or not isinstance(cell, int) or not 0 <= cell < count:
            raise ValueError(f"cell must be an id in [0, {count - 1}], got {cell!r}")
        children = np.empty(self.max_cells, dtype=np.int64)
        clean = np.empty((self.max_cells, self.num_actions), dtype=np.bool_)
        parts = kernels.split_cell(self.arrays(), run, cell, None if halve else True, children, clean)
        if parts < 0:
            raise MapFullError(
                f"splitting cell {cell} (run {run}) would exceed max_cells={self.max_cells}; build the map with a "
                "larger capacity"
            )
        return self.result(run, cell, children[:parts], clean[:parts])

    def result(self, run: int, parent: int, children: np.ndarray, clean: np.ndarray) -> SplitResult:
        """The :class:`SplitResult` of a split's ``children`` ids and ``clean`` flags (kernel
        outputs), with the parts' untried actions (:func:`~torchrl_stereonav.core.statemap.untried_actions`)."""
        boxes = self.boxes[run, torch.from_numpy(children.copy())].clone()
        untried = np.empty((len(children), self.num_actions), dtype=np.bool_)
        ids = np.ascontiguousarray(children, dtype=np.int64)
        kernels.untried_actions(self._counts.numpy(), run, ids, len(ids), untried)
        return SplitResult(run, parent, tuple(children.tolist()), boxes, torch.from_numpy(clean.copy()),
                           torch.from_numpy(untried))  # fmt: skip

    # ------------------------------------------------------------------ state dict
    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):  # fmt: skip
        names = ("table", "boxes", "parents", "cells", "fail", "succeed")
        missing = [prefix + n for n in names if prefix + n not in state_dict]
        if len(missing) == len(names):
            # Nothing of the map: torch's rule for missing keys (load_state_dict raises them
            # when strict, and leaves the map as it is otherwise; TorchRL's EnvCreator
            # reloads a fresh env's empty state dict with strict=False).
            missing_keys.extend(missing)
            return
        if missing:
            raise ValueError(f"corrupted or mismatched HybridStateMap state_dict: it lacks {missing}")
        self.check_state({n: state_dict[prefix + n] for n in names})
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)  # fmt: skip
        self._counts.zero_()
        kernels.count_all(self.fail.numpy(), self.succeed.numpy(), self._counts.numpy(), self.boxes.numpy(),
                          self.cells.numpy())  # fmt: skip

    def check_state(self, loaded: dict[str, torch.Tensor]) -> None:
        """Raises ``ValueError`` unless ``loaded`` is a consistent map of this grid and capacity."""

        def fail(reason: str) -> None:
            raise ValueError(f"corrupted or mismatched HybridStateMap state_dict: {reason}")

        for name in ("table", "boxes", "parents", "cells", "fail", "succeed"):
            value, mine = loaded[name], getattr(self, name)
            if not isinstance(value, torch.Tensor) or value.shape != mine.shape or value.dtype != mine.dtype:
                fail(f"{name} must be a {mine.dtype} tensor of shape {tuple(mine.shape)}, got "
                     f"{getattr(value, 'dtype', type(value).__name__)} {tuple(getattr(value, 'shape', ()))}")  # fmt: skip
        table, boxes, cells = loaded["table"], loaded["boxes"], loaded["cells"]
        for run in range(self.num_runs):
            n = int(cells[run])
            if not self.initial_cells <= n <= self.max_cells:
                fail(f"run {run} has {n} cells, outside [{self.initial_cells}, {self.max_cells}]")
            if int(table[run].min()) < 0 or int(table[run].max()) >= n:
                fail(f"run {run}'s table holds cell ids outside [0, {n - 1}]")
            expected = torch.empty_like(table[run])
            for cell, (x0, x1, d0, d1) in enumerate(boxes[run, :n].tolist()):
                if not (0 <= x0 < x1 <= table.shape[1] and 0 <= d0 < d1 <= table.shape[2]):
                    fail(f"cell {cell} of run {run} has an empty or out-of-grid box {(x0, x1, d0, d1)}")
                expected[x0:x1, d0:d1] = cell
            area = int(((boxes[run, :n, 1] - boxes[run, :n, 0]) * (boxes[run, :n, 3] - boxes[run, :n, 2])).sum())
            if area != table[run].numel() or not torch.equal(expected, table[run]):
                fail(f"run {run}'s boxes do not partition the grid as its table says")

    def extra_repr(self) -> str:
        return (
            f"n_x={self.n_x}, n_d={self.n_d}, d_edges={self.d_edges}, runs={self.runs}, "
            f"num_cells={self.num_cells}, max_cells={self.max_cells}"
        )
