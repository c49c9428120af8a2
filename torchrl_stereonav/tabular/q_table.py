"""A table of action values with the keys of a neural Q network."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from torchrl_stereonav._checks import check_tensor
from torchrl_stereonav.core.arrays import TableArrays

__all__ = ["TabularQ"]


class TabularQ(TensorDictModuleBase):
    """``state_index`` -> ``action_value``: one row of Q values per cell.

    It reads and writes the same keys as a neural Q network, so TorchRL's
    :class:`~torchrl.modules.QValueModule` / ``QValueActor``, the paper's
    exploration module and :class:`~torchrl_stereonav.tabular.WatkinsQLambda`
    work on it unchanged, and a network can take its place.

    The table has a fixed capacity of ``max_cells`` rows (the map's capacity):
    cells created by splits take rows that already exist, so the table's size
    never changes while the map grows. Values start at zero (the paper gives no
    initial values). All actions of an unvisited cell then tie; the exploration
    module breaks ties uniformly at random, so no action index is favoured.

    It follows the map's splits (:class:`~torchrl_stereonav.statemap.SplitFollower`):
    new cells inherit their parent's row. With ``forgive_clean`` an inherited
    negative value is reset to 0 in a part where that action only ever
    succeeded (``SplitResult.clean_actions``): the negative value came from the
    part it was split away from, and keeping it would leave the part as
    "ambiguous" as its parent. With ``forgive_untried`` (not the paper; the ``best``
    preset's) the same holds for an action the part has neither failed nor succeeded
    (``SplitResult.untried_actions``): under the paper's rule a negative value keeps
    an action untried while another is >= 0, so the part would never learn it.

    Args:
        max_cells: rows (the map's capacity).
        num_actions: columns.

    Keyword Args:
        runs: ``None`` (one table; ``table`` is ``[max_cells, A]``, ids of any shape)
            or R (``table`` is ``[R, max_cells, A]``, ids ``[R, ...]``, one table per run).
        forgive_clean: see above.
        forgive_untried: see above.
        trainable: the table (an ``nn.Parameter``) requires gradients, so that a TorchRL
            loss trains it, e.g. ``DQNLoss(QValueActor(TabularQ(..., trainable=True), ...))``.
            The Watkins learner and splits update it in place (under ``no_grad``) either way.
        dtype: of the values (float64 keeps long tabular runs exactly reproducible).
        in_key, out_key: the entries read and written.

    Examples:
        >>> from tensordict import TensorDict
        >>> q = TabularQ(70, 5)
        >>> q.table[3] = torch.tensor([1.0, -2.0, 0.5, 0.0, 0.0], dtype=torch.float64)
        >>> q(TensorDict({"state_index": torch.tensor([3, 0])}, [2]))["action_value"][0].tolist()
        [1.0, -2.0, 0.5, 0.0, 0.0]
        >>> runs = TabularQ(70, 5, runs=2)
        >>> runs.table[1, 3, 0] = 7.0
        >>> runs(TensorDict({"state_index": torch.tensor([[3], [3]])}, [2, 1]))["action_value"][:, 0, 0].tolist()
        [0.0, 7.0]
    """

    def __init__(
        self,
        max_cells: int,
        num_actions: int,
        *,
        runs: int | None = None,
        forgive_clean: bool = True,
        forgive_untried: bool = False,
        trainable: bool = False,
        dtype: torch.dtype = torch.float64,
        in_key: str = "state_index",
        out_key: str = "action_value",
    ) -> None:
        super().__init__()
        for name, value in (("max_cells", max_cells), ("num_actions", num_actions), ("runs", runs)):
            if value is None and name == "runs":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        for name, flag in (("forgive_clean", forgive_clean), ("forgive_untried", forgive_untried),
                           ("trainable", trainable)):  # fmt: skip
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be a bool, got {flag!r}")
        self.runs, self.forgive_clean, self.forgive_untried = runs, forgive_clean, forgive_untried
        self.in_keys, self.out_keys = [in_key], [out_key]
        shape = (max_cells, num_actions) if runs is None else (runs, max_cells, num_actions)
        # A parameter, so that TorchRL losses (DQNLoss on QValueActor(TabularQ)) find and
        # train it; frozen unless ``trainable``. The Watkins learner and splits write it in
        # place under no_grad either way.
        self.table = nn.Parameter(torch.zeros(shape, dtype=dtype), requires_grad=trainable)
        self._offsets: dict = {}  # cached run offsets of flat_index

    @property
    def values(self) -> torch.Tensor:
        """The table as ``[runs, max_cells, A]`` (a view; one run without runs)."""
        return self.table if self.runs is not None else self.table.unsqueeze(0)

    @property
    def max_cells(self) -> int:
        return self.table.shape[-2]

    @property
    def num_actions(self) -> int:
        return self.table.shape[-1]

    def flat_index(self, index: torch.Tensor) -> torch.Tensor:
        """Row numbers of ``values.view(-1, A)`` for cell ids (``[R, ...]`` with runs)."""
        if self.runs is None:
            return index
        if index.dim() == 0 or index.shape[0] != self.runs:
            raise ValueError(
                f"a table of {self.runs} runs takes {self.in_keys[0]} with a leading dimension of "
                f"{self.runs}, got shape {tuple(index.shape)}"
            )
        key = (index.dim(), index.device)
        offsets = self._offsets.get(key)
        if offsets is None:  # one per index rank: build each once
            runs = torch.arange(self.runs, device=index.device) * self.max_cells
            offsets = self._offsets[key] = runs.view(self.runs, *([1] * (index.dim() - 1)))
        return offsets + index

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        index = tensordict.get(self.in_keys[0])
        if index.dtype != torch.int64:
            raise TypeError(f"{self.in_keys[0]} must be int64 cell ids, got {index.dtype}")
        if index.numel():
            flat = index.detach().cpu().numpy()
            low, high = int(flat.min()), int(flat.max())
            if low < 0 or high >= self.max_cells:
                raise IndexError(f"{self.in_keys[0]} must lie in [0, {self.max_cells - 1}], got values in [{low}, {high}]")
        rows = self.flat_index(index)
        # index_select copies for any index shape (a 0-dim index would give a view of
        # the row, and the learner's next update would change a stored value).
        values = self.values.view(-1, self.num_actions).index_select(0, rows.reshape(-1).to(self.table.device))
        tensordict.set(self.out_keys[0], values.reshape(*index.shape, self.num_actions))
        return tensordict

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Same dtype and shape (no silent cast of a float32 table), finite values.
        check_tensor("TabularQ", prefix + "table", state_dict.get(prefix + "table"), dtype=self.table.dtype,
                     shape=list(self.table.shape), finite=True)  # fmt: skip
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def array(self) -> np.ndarray:
        """A NumPy view of the table as ``[runs, max_cells, A]`` (the kernels' layout; CPU)."""
        return self.values.detach().numpy()

    def arrays(self) -> TableArrays:
        """The kernels' :class:`~torchrl_stereonav.core.arrays.TableArrays`: :meth:`array`, the
        same memory flat, and the forgiveness flags of a split."""
        values = self.array()
        return TableArrays(values.reshape(-1), values, self.forgive_clean, self.forgive_untried)

    def follow_arrays(self) -> TableArrays:
        """What :func:`~torchrl_stereonav.core.loop.split_and_follow` needs of the table to
        follow a split (:class:`~torchrl_stereonav.statemap.SplitTrigger` passes it): its
        :meth:`arrays`. New cells take their parent's row, forgiving clean actions, and
        untried ones with ``forgive_untried``; other rows never change
        (:func:`torchrl_stereonav.core.tabular.inherit`)."""
        return self.arrays()
