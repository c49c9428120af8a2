"""The paper's hybrid state map (section 2.3) as a TorchRL observation transform.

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

Splitting (the paper's Figure 4 is lost; this is the design, from its text)
    The quantizer keeps the experience lists of section 2.3 as two boolean
    grids per action: ``fail[a, x, d]`` is set when action ``a`` taken at
    physical state ``(x, d)`` received an instant negative reward, ``succeed``
    otherwise. A cell's lists for action ``a`` are the grid points of that
    action inside the cell's rectangle, so they are bounded by the grid, never
    grow with the number of steps, and are partitioned by a split for free.
    ``split(cell)`` cuts the cell recursively. A part is cut again while one of
    its *ambiguous* actions (both lists non-empty) has its fail and succeed
    points at two or more distinct physical states; it stops when no action is
    ambiguous, or every ambiguity sits on one physical state (the same state in
    both lists: no cut can help), which includes a part of one physical state.
    The cut, along ``x`` or ``d'``, is the one that best separates fail from
    succeed: the lowest weighted Gini impurity ``sum_a sum_side 2 F S / (F + S)``
    over the ambiguous actions, among cuts with points on both sides. Ties go
    to the cut whose halves are most equal in size, then to ``x`` before
    ``d'``, then to the lower position, so splits are deterministic. Every
    fail and succeed state of an action that an axis-aligned cut can separate
    thus ends in different cells (even where no single cut lowers the impurity,
    as in a 2 x 2 checkerboard of outcomes).

Ids
    The first part (lowest ``x``, then lowest ``d'``) keeps the parent's id; the
    other parts get the next free ids. Ids are therefore dense in
    ``[0, num_cells)``, cells not split keep their ids, and
    ``num_cells = initial + created``. :func:`grow_rows` makes the children
    inherit the parent's row of a Q table.

Specs
    ``state_index`` is declared as ``Categorical(max_cells)``: a fixed capacity,
    so specs never go stale as cells split and ``check_env_specs`` passes after
    any number of splits. A split that would exceed the capacity raises.
    Put the quantizer on the outer env (not inside ``ParallelEnv`` workers):
    it is mutated by splits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs.transforms import Transform

# Impurities closer than this are ties (they are sums of ratios of small counts).
_TOLERANCE = 1e-9

__all__ = ["HybridStateQuantizer", "SplitResult", "grow_rows", "log_edges", "uniform_edges"]


def uniform_edges(width: int, segments: int) -> list[int]:
    """``segments + 1`` integer edges cutting ``[0, width)`` into near-equal segments.

    Examples:
        >>> uniform_edges(320, 10)[:4]
        [0, 32, 64, 96]
        >>> uniform_edges(320, 3)
        [0, 107, 213, 320]
    """
    if isinstance(segments, bool) or not isinstance(segments, int) or not 1 <= segments <= width:
        raise ValueError(f"n_x must be an int in [1, {width}] (segments of >= 1 px), got {segments!r}")
    return [round(i * width / segments) for i in range(segments + 1)]


def log_edges(regions: int, low: int = 1, high: int = 32) -> list[int]:
    """The ``regions - 1`` inner edges of a logarithmic cut of ``d'``.

    Geometric between ``low`` and ``high``, rounded to integers.

    Examples:
        >>> log_edges(7)
        [1, 2, 4, 8, 16, 32]
        >>> log_edges(5, 1, 27)
        [1, 3, 9, 27]
    """
    if isinstance(regions, bool) or not isinstance(regions, int) or regions < 1:
        raise ValueError(f"n_d must be an int >= 1, got {regions!r}")
    if regions == 1:
        return []
    if regions == 2:
        return [low]
    if not 0 < low < high:
        raise ValueError(f"log edges need 0 < low < high, got low={low!r}, high={high!r}")
    edges = [round(low * (high / low) ** (i / (regions - 2))) for i in range(regions - 1)]
    if len(set(edges)) != len(edges):
        raise ValueError(
            f"{regions} logarithmic d' regions between {low} and {high} would repeat an "
            f"integer edge ({edges}); widen [low, high] or use fewer regions"
        )
    return edges


@dataclass(frozen=True)
class SplitResult:
    """What a :meth:`HybridStateQuantizer.split` did.

    Attributes:
        parent: the cell that was split (it keeps its id for the first part).
        children: ids of all parts, ``children[0] == parent``; ``(parent,)`` when
            nothing was split.
        boxes: ``[len(children), 4]`` rectangles ``(x0, x1, d0, d1)`` (half-open,
            in grid coordinates: ``d`` is ``d' - d_low``).
        clean_actions: ``[len(children), num_actions]`` bool: the action has
            succeeded and never failed anywhere in that part. A learner may use
            it to forgive an inherited negative Q value of such an action.
    """

    parent: int
    children: tuple[int, ...]
    boxes: torch.Tensor
    clean_actions: torch.Tensor

    @property
    def new_cells(self) -> tuple[int, ...]:
        """The ids created by the split (all children but the first)."""
        return self.children[1:]


def grow_rows(table: torch.Tensor, result: SplitResult) -> torch.Tensor:
    """Grows a per-cell table (e.g. Q values ``[num_cells, A]``) after a split.

    New cells get a copy of the parent's row; every other row is untouched.

    Examples:
        >>> q = torch.arange(6.0).reshape(3, 2)
        >>> r = SplitResult(1, (1, 3), torch.zeros(2, 4, dtype=torch.long), torch.ones(2, 2, dtype=torch.bool))
        >>> grow_rows(q, r)
        tensor([[0., 1.],
                [2., 3.],
                [4., 5.],
                [2., 3.]])
    """
    new = result.new_cells
    if not new:
        return table
    if new[0] != table.shape[0] or list(new) != list(range(new[0], new[0] + len(new))):
        raise ValueError(
            f"table has {table.shape[0]} rows but the split created cells {list(new)}; "
            "grow tables after every split, in order"
        )
    return torch.cat((table, table[result.parent].unsqueeze(0).expand(len(new), *table.shape[1:])))


class HybridStateQuantizer(Transform):
    """Maps the physical state ``(x_left, d')`` to a splittable conceptual cell id.

    See the module docstring for the grid, the static cut, splitting and ids.

    Args:
        n_x: uniform ``x_left`` segments (paper: 10; Figure 7 also 320 and 3).
        n_d: logarithmic ``d'`` regions (paper: 7).

    Keyword Args:
        d_edges: explicit inner ``d'`` edges (``n_d - 1`` increasing ints); default
            :func:`log_edges` ``(n_d)``.
        image_width: the ``x_left`` range ``[0, image_width)`` (paper: 320).
        d_range: ``(d_low, d_high)``, the integer ``d'`` rows of the physical grid.
            Default ``(-32, 127)``: the 6-cm target's ``d'`` stays below ~47 px
            whenever it is visible, a 3-cm one below ~115 px.
        num_actions: actions with experience lists (paper: 5).
        max_cells: capacity declared in the spec of ``state_index``.
        in_key: the physical-state entry (``[..., 2]`` int64).
        out_key: the cell-id entry.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stereonav import StereoNavEnv
        >>> quantizer = HybridStateQuantizer(10, 7)
        >>> env = TransformedEnv(StereoNavEnv(seed=0), quantizer)
        >>> quantizer.num_cells
        70
        >>> quantizer.lookup(torch.tensor([[0, 0], [319, 40], [45, 3]])).tolist()
        [0, 69, 9]
        >>> # Action 2 failed at x_left 40..47 but succeeded at 32..39, in cell 1*7+2.
        >>> phys = torch.tensor([[x, 3] for x in range(32, 48)])
        >>> quantizer.record(phys, torch.full((16,), 2), torch.arange(16) >= 8)
        >>> result = quantizer.split(9)
        >>> result.children, quantizer.num_cells
        ((9, 70), 71)
        >>> quantizer.lookup(torch.tensor([[39, 3], [40, 3]])).tolist()
        [9, 70]
    """

    def __init__(
        self,
        n_x: int = 10,
        n_d: int = 7,
        *,
        d_edges: Sequence[int] | None = None,
        image_width: int = 320,
        d_range: tuple[int, int] = (-32, 127),
        num_actions: int = 5,
        max_cells: int = 4096,
        in_key: str = "physical_state",
        out_key: str = "state_index",
    ) -> None:
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        if isinstance(image_width, bool) or not isinstance(image_width, int) or image_width < 1:
            raise ValueError(f"image_width must be a positive int, got {image_width!r}")
        d_low, d_high = d_range
        if not (isinstance(d_low, int) and isinstance(d_high, int) and d_low < d_high):
            raise ValueError(f"d_range must be two ints (d_low < d_high), got {d_range!r}")
        if isinstance(num_actions, bool) or not isinstance(num_actions, int) or num_actions < 1:
            raise ValueError(f"num_actions must be a positive int, got {num_actions!r}")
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
        self.n_x, self.n_d = n_x, n_d
        self.image_width, self.d_low, self.d_high = image_width, d_low, d_high
        self.num_actions, self.max_cells = num_actions, max_cells
        self.x_edges, self.d_edges = x_edges, d_edges
        rows = d_high - d_low + 1
        grid_d = [0] + [e - d_low for e in d_edges] + [rows]
        boxes = [
            (x_edges[i], x_edges[i + 1], grid_d[j], grid_d[j + 1])
            for i in range(n_x)
            for j in range(n_d)
        ]
        boxes = torch.tensor(boxes, dtype=torch.int64)
        table = torch.empty(image_width, rows, dtype=torch.int64)
        for cell, (x0, x1, d0, d1) in enumerate(boxes.tolist()):
            table[x0:x1, d0:d1] = cell
        self.register_buffer("table", table)
        self.register_buffer("boxes", boxes)
        self.register_buffer("parents", torch.full((initial,), -1, dtype=torch.int64))
        self.register_buffer("fail", torch.zeros(num_actions, image_width, rows, dtype=torch.bool))
        self.register_buffer("succeed", torch.zeros(num_actions, image_width, rows, dtype=torch.bool))
        # Speed only (not saved; rebuilt from the grids on load): per cell and action,
        # the number of fail points, succeed points and distinct points, so that a split
        # attempt on a cell with nothing to cut (the common case of a loop trigger) is
        # answered without looking at the grids. A batched record that enters the same
        # new point twice counts it twice: the counts are upper bounds whose zeros are
        # exact, so they never hide a possible cut (the grids decide when they pass).
        self.register_buffer("_counts", torch.zeros(max_cells, num_actions, 3, dtype=torch.int64), persistent=False)
        self.initial_cells = initial

    # ------------------------------------------------------------------ lookup
    @property
    def num_cells(self) -> int:
        """Current number of cells (``initial_cells`` + cells created by splits)."""
        return self.boxes.shape[0]

    def grid_index(self, physical_state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Grid coordinates ``(x, d' - d_low)`` of ``[..., 2]`` physical states.

        ``x_left`` must lie in ``[0, image_width)``; ``d'`` outside the grid rows is
        taken at the nearest row (the open-ended first and last ``d'`` regions).
        """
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
        x = physical_state[..., 0].long()
        if x.numel() and (int(x.min()) < 0 or int(x.max()) >= self.image_width):
            raise ValueError(
                f"x_left must lie in [0, {self.image_width - 1}], got values in "
                f"[{int(x.min())}, {int(x.max())}]"
            )
        d = (physical_state[..., 1].long() - self.d_low).clamp(0, self.d_high - self.d_low)
        return x, d

    def lookup(self, physical_state: torch.Tensor) -> torch.Tensor:
        """Cell ids (int64, shape ``[...]``) of ``[..., 2]`` physical states."""
        x, d = self.grid_index(physical_state)
        table = self.table
        flat = (x * table.shape[1] + d).to(table.device)
        # index_select copies for any shape (table.view(-1)[i] with a 0-dim i would be a
        # view into the map, and a later split would change the returned id).
        return table.view(-1).index_select(0, flat.reshape(-1)).reshape(flat.shape)

    def _apply_transform(self, physical_state: torch.Tensor) -> torch.Tensor:
        return self.lookup(physical_state).to(physical_state.device)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        in_spec = observation_spec[self.in_keys[0]]
        observation_spec[self.out_keys[0]] = Categorical(
            self.max_cells,
            shape=in_spec.shape[:-1],
            dtype=torch.int64,
            device=in_spec.device,
        )
        return observation_spec

    # ------------------------------------------------------------------ experience
    def record(self, physical_state: torch.Tensor, action: torch.Tensor, failed: torch.Tensor) -> None:
        """Adds physical states to the fail or succeed list of their (cell, action).

        Args:
            physical_state: ``[N, 2]`` (or ``[..., 2]``) where the actions were taken.
            action: ``[N]`` int actions in ``[0, num_actions)``.
            failed: ``[N]`` bool, True where the instant reward was negative.
        """
        x, d = self.grid_index(physical_state)
        action = torch.as_tensor(action).reshape(-1).long().to(self.fail.device)
        failed = torch.as_tensor(failed).reshape(-1).bool().to(self.fail.device)
        if action.numel() != x.numel() or failed.numel() != x.numel():
            raise ValueError(
                f"record needs one action and one failed flag per physical state, got "
                f"{x.numel()} states, {action.numel()} actions, {failed.numel()} flags"
            )
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= self.num_actions):
            raise ValueError(f"action must lie in [0, {self.num_actions - 1}]")
        x, d = x.reshape(-1).to(self.fail.device), d.reshape(-1).to(self.fail.device)
        # OR the flags in with a max-scatter on the grids' bytes: deterministic when
        # several robots record the same state, and no boolean-mask indexing (a sync).
        flat = (action * self.fail.shape[1] + x) * self.fail.shape[2] + d
        had_fail, had_succeed = self.fail.view(-1)[flat], self.succeed.view(-1)[flat]
        fresh = torch.stack((failed & ~had_fail, ~failed & ~had_succeed, ~(had_fail | had_succeed)), dim=-1)
        cells = self.table.view(-1)[x * self.table.shape[1] + d]
        slots = (cells * self.num_actions + action).unsqueeze(-1) * 3 + torch.arange(3, device=flat.device)
        self._counts.view(-1).index_add_(0, slots.reshape(-1), fresh.reshape(-1).long())
        for grid, flags in ((self.fail, failed), (self.succeed, ~failed)):
            grid.view(-1).view(torch.uint8).scatter_reduce_(0, flat, flags.to(torch.uint8), "amax")

    def _box(self, cell: int) -> tuple[int, int, int, int]:
        return tuple(self.boxes[cell].tolist())

    def experience(self, cell: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(fail, succeed)`` bool ``[num_actions, w, h]`` lists of one cell (views)."""
        x0, x1, d0, d1 = self._box(cell)
        return self.fail[:, x0:x1, d0:d1], self.succeed[:, x0:x1, d0:d1]

    def ambiguous_actions(self, cell: int) -> torch.Tensor:
        """``[num_actions]`` bool: the action has both a fail and a succeed record in ``cell``."""
        fail, succeed = self.experience(cell)
        return fail.flatten(1).any(1) & succeed.flatten(1).any(1)

    # ------------------------------------------------------------------ splitting
    def split(self, cell: int) -> SplitResult:
        """Recursively splits ``cell`` by its experience lists (see the module docstring).

        Returns:
            A :class:`SplitResult`; ``children == (cell,)`` when no cut helps.

        Raises:
            ValueError: for an unknown cell id, or if the split would exceed ``max_cells``.
        """
        if isinstance(cell, torch.Tensor):
            cell = int(cell)
        if not isinstance(cell, int) or not 0 <= cell < self.num_cells:
            raise ValueError(f"cell must be an id in [0, {self.num_cells - 1}], got {cell!r}")
        parts = self._cut(self._box(cell)) if self.may_split(cell) else [self._box(cell)]
        if len(parts) > 1 and self.num_cells + len(parts) - 1 > self.max_cells:
            raise ValueError(
                f"splitting cell {cell} into {len(parts)} parts would exceed max_cells="
                f"{self.max_cells}; build the quantizer with a larger capacity"
            )
        parts.sort(key=lambda box: (box[0], box[2]))
        children = [cell] + list(range(self.num_cells, self.num_cells + len(parts) - 1))
        boxes = torch.tensor(parts, dtype=torch.int64).reshape(-1, 4)
        if len(parts) > 1:
            for child, (x0, x1, d0, d1) in zip(children, parts):
                self.table[x0:x1, d0:d1] = child
            self.boxes[cell] = boxes[0]
            self.boxes = torch.cat((self.boxes, boxes[1:].to(self.boxes.device)))
            self.parents = torch.cat(
                (self.parents, torch.full((len(parts) - 1,), cell, dtype=torch.int64,
                                          device=self.parents.device))  # fmt: skip
            )
        if len(parts) > 1:
            self._count_cells(children)
        counts = self._counts[torch.tensor(children, device=self._counts.device)]
        clean = (counts[..., 1] > 0) & (counts[..., 0] == 0)
        return SplitResult(cell, tuple(children), boxes, clean.cpu())

    def may_split(self, cells: int | torch.Tensor) -> bool | torch.Tensor:
        """False where :meth:`split` certainly finds nothing to cut.

        That is, no action of the cell is ambiguous with its fail and succeed points
        at two or more distinct physical states (read from per-cell counts, without
        touching the grids). ``cells``: one id (gives a bool) or an int64 tensor of
        ids (gives a bool tensor of the same shape).
        """
        f, s, u = self._counts[cells].unbind(-1)
        verdict = ((f > 0) & (s > 0) & (u >= 2)).any(-1)
        return bool(verdict) if verdict.dim() == 0 else verdict

    def _count_cells(self, cells) -> None:
        """Recounts the experience points of ``cells`` from the grids (exact)."""
        for cell in cells:
            x0, x1, d0, d1 = self._box(cell)
            fail = self.fail[:, x0:x1, d0:d1].flatten(1)
            succeed = self.succeed[:, x0:x1, d0:d1].flatten(1)
            self._counts[cell] = torch.stack((fail.sum(1), succeed.sum(1), (fail | succeed).sum(1)), dim=-1)

    def _cut(self, box: tuple[int, int, int, int]) -> list[tuple[int, int, int, int]]:
        x0, x1, d0, d1 = box
        fail = self.fail[:, x0:x1, d0:d1]
        succeed = self.succeed[:, x0:x1, d0:d1]
        ambiguous = fail.flatten(1).any(1) & succeed.flatten(1).any(1)
        fail, succeed = fail[ambiguous], succeed[ambiguous]
        # Separable: some ambiguous action has its fail and succeed points at two or more
        # distinct physical states. Otherwise the conflict sits on one state and no cut helps.
        if not bool(((fail | succeed).flatten(1).sum(1) >= 2).any()):
            return [box]
        fail, succeed = fail.double(), succeed.double()
        best = None  # (impurity, imbalance, axis, offset)
        for axis, size in ((0, x1 - x0), (1, d1 - d0)):
            if size < 2:
                continue
            # Points per slice along the axis, then counts left of every cut 1..size-1.
            other = 2 if axis == 0 else 1
            f_slices, s_slices = fail.sum(other), succeed.sum(other)  # [A', size]
            f_left, s_left = f_slices.cumsum(1)[:, :-1], s_slices.cumsum(1)[:, :-1]
            f_right = f_slices.sum(1, keepdim=True) - f_left
            s_right = s_slices.sum(1, keepdim=True) - s_left
            impurity = (_gini(f_left, s_left) + _gini(f_right, s_right)).sum(0)  # [size-1]
            # Only cuts with points on both sides separate anything.
            valid = ((f_left + s_left).sum(0) > 0) & ((f_right + s_right).sum(0) > 0)
            if not bool(valid.any()):
                continue
            impurity = torch.where(valid, impurity, torch.inf)
            positions = torch.arange(1, size, dtype=torch.float64)
            imbalance = (2 * positions - size).abs()
            # Lexicographic minimum: impurity (to a tolerance), then balance, then position.
            lowest = impurity.min()
            tied = impurity <= lowest + _TOLERANCE
            i = int(torch.where(tied, imbalance, torch.inf).argmin())
            candidate = (float(lowest), float(imbalance[i]), axis, i + 1)
            if best is None or candidate < best:
                best = candidate
        assert best is not None  # two distinct points always differ along some axis
        _, _, axis, offset = best
        if axis == 0:
            halves = [(x0, x0 + offset, d0, d1), (x0 + offset, x1, d0, d1)]
        else:
            halves = [(x0, x1, d0, d0 + offset), (x0, x1, d0 + offset, d1)]
        return self._cut(halves[0]) + self._cut(halves[1])

    # ------------------------------------------------------------------ state dict
    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):  # fmt: skip
        # Splits change the sizes of boxes and parents: adopt the saved sizes, after
        # checking that the saved map is a consistent partition of this grid.
        names = ("table", "boxes", "parents", "fail", "succeed")
        missing = [prefix + n for n in names if prefix + n not in state_dict]
        if missing:
            raise RuntimeError(f"HybridStateQuantizer state_dict lacks {missing}")
        loaded = {n: state_dict[prefix + n] for n in names}
        self._check_loaded(loaded)
        for name in ("boxes", "parents"):
            setattr(self, name, loaded[name].clone().to(getattr(self, name).device))
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)  # fmt: skip
        self._counts.zero_()
        self._count_cells(range(self.num_cells))

    def _check_loaded(self, loaded: dict[str, torch.Tensor]) -> None:
        def fail(reason: str) -> None:
            raise ValueError(f"corrupted or mismatched HybridStateQuantizer state_dict: {reason}")

        table, boxes, parents = loaded["table"], loaded["boxes"], loaded["parents"]
        if table.shape != self.table.shape or table.dtype != torch.int64:
            fail(f"table has shape {tuple(table.shape)}, this grid needs {tuple(self.table.shape)}")
        for name in ("fail", "succeed"):
            if loaded[name].shape != self.fail.shape or loaded[name].dtype != torch.bool:
                fail(f"{name} has shape {tuple(loaded[name].shape)}, expected {tuple(self.fail.shape)}")
        n = boxes.shape[0] if boxes.dim() == 2 else -1
        if boxes.dim() != 2 or boxes.shape[1] != 4 or not self.initial_cells <= n <= self.max_cells:
            fail(f"boxes must be [num_cells, 4] with {self.initial_cells} <= num_cells <= {self.max_cells}")
        if parents.shape != (n,):
            fail(f"parents has shape {tuple(parents.shape)}, expected ({n},)")
        if int(table.min()) < 0 or int(table.max()) >= n:
            fail(f"table holds cell ids outside [0, {n - 1}]")
        expected = torch.empty_like(table)
        for cell, (x0, x1, d0, d1) in enumerate(boxes.tolist()):
            if not (0 <= x0 < x1 <= table.shape[0] and 0 <= d0 < d1 <= table.shape[1]):
                fail(f"cell {cell} has an empty or out-of-grid box {(x0, x1, d0, d1)}")
            expected[x0:x1, d0:d1] = cell
        area = int(((boxes[:, 1] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 2])).sum())
        if area != table.numel() or not torch.equal(expected, table):
            fail("the boxes do not partition the grid as the table says")

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n_x={self.n_x}, n_d={self.n_d}, d_edges={self.d_edges}, "
            f"num_cells={self.num_cells}, max_cells={self.max_cells})"
        )


def _gini(fail: torch.Tensor, succeed: torch.Tensor) -> torch.Tensor:
    """Weighted Gini impurity ``2 F S / (F + S)`` (0 where a side is empty)."""
    total = fail + succeed
    return torch.where(total > 0, 2 * fail * succeed / total.clamp_min(1), torch.zeros_like(total))

