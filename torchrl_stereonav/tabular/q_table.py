"""A table of action values with the keys of a neural Q network."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_stereonav.transforms.quantizer import SplitResult, grow_rows

__all__ = ["TabularQ"]


class TabularQ(TensorDictModuleBase):
    """``state_index`` -> ``action_value``: one row of Q values per cell.

    It reads and writes the same keys as a neural Q network, so TorchRL's
    :class:`~torchrl.modules.QValueModule` / ``QValueActor``, the paper's
    exploration module and :class:`~torchrl_stereonav.tabular.WatkinsQLambda`
    work on it unchanged, and a network can take its place.

    Values start at zero (the paper gives no initial values). All actions of an
    unvisited cell then tie; the exploration module breaks ties uniformly at
    random, so no action index is favoured.

    Args:
        num_cells: rows (the map's current number of cells).
        num_actions: columns.

    Keyword Args:
        dtype: of the values (float64 keeps long tabular runs exactly reproducible).
        in_key, out_key: the entries read and written.

    Examples:
        >>> from tensordict import TensorDict
        >>> q = TabularQ(70, 5)
        >>> q.table[3] = torch.tensor([1.0, -2.0, 0.5, 0.0, 0.0], dtype=torch.float64)
        >>> q(TensorDict({"state_index": torch.tensor([3, 0])}, [2]))["action_value"][0].tolist()
        [1.0, -2.0, 0.5, 0.0, 0.0]
    """

    def __init__(
        self,
        num_cells: int,
        num_actions: int,
        *,
        dtype: torch.dtype = torch.float64,
        in_key: str = "state_index",
        out_key: str = "action_value",
    ) -> None:
        super().__init__()
        for name, value in (("num_cells", num_cells), ("num_actions", num_actions)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        self.in_keys, self.out_keys = [in_key], [out_key]
        self.register_buffer("table", torch.zeros(num_cells, num_actions, dtype=dtype))

    @property
    def num_cells(self) -> int:
        return self.table.shape[0]

    @property
    def num_actions(self) -> int:
        return self.table.shape[1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        index = tensordict.get(self.in_keys[0])
        if index.dtype != torch.int64:
            raise TypeError(f"{self.in_keys[0]} must be int64 cell ids, got {index.dtype}")
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= self.num_cells):
            raise IndexError(
                f"{self.in_keys[0]} must lie in [0, {self.num_cells - 1}] (grow the table after "
                f"each split), got values in [{int(index.min())}, {int(index.max())}]"
            )
        # index_select copies for any index shape (table[i] with a 0-dim i would be a
        # view of the row, and the learner's next update would change a stored value).
        values = self.table.index_select(0, index.reshape(-1).to(self.table.device))
        tensordict.set(self.out_keys[0], values.reshape(*index.shape, self.num_actions))
        return tensordict

    def grow(self, result: SplitResult, *, forgive_clean: bool = True) -> None:
        """Adds rows for the cells a split created; they inherit the parent's row.

        With ``forgive_clean`` an inherited negative value is reset to 0 in a part
        where that action only ever succeeded (``result.clean_actions``): the
        negative value came from the part it was split away from, and keeping it
        would leave the part as "ambiguous" as its parent. Untouched rows never change.
        """
        self.table = grow_rows(self.table, result)
        if forgive_clean:
            children = torch.tensor(result.children, device=self.table.device)
            rows = self.table[children]
            clean = result.clean_actions.to(self.table.device)
            self.table[children] = torch.where(clean & (rows < 0), torch.zeros_like(rows), rows)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: D401
        # The table grows with the map: adopt the saved number of rows.
        saved = state_dict.get(prefix + "table")
        if isinstance(saved, torch.Tensor) and saved.dim() == 2 and saved.shape[1] == self.num_actions:
            self.table = torch.empty_like(saved, device=self.table.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
