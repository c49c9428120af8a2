"""The Figure 6 state-map plot draws every cell, split ones dashed."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402

from torchrl_stereonav.plotting import plot_state_map  # noqa: E402
from torchrl_stereonav.transforms import HybridStateQuantizer  # noqa: E402


def test_state_map_solid_initial_and_dashed_split_cells(tmp_path):
    q = HybridStateQuantizer()
    phys = torch.tensor([[x, 3] for x in range(32, 48)])
    q.record(phys, torch.full((16,), 2), torch.arange(16) >= 8)
    q.split(9)
    ax = plot_state_map(q, greedy_action=torch.arange(q.num_cells) % 5)
    assert len(ax.patches) == 71
    dashed = [p for p in ax.patches if p.get_linestyle() == "--"]
    assert len(dashed) == 2  # the split cell and its new sibling
    assert ax.get_yscale() == "symlog"
    assert "1 created" in ax.get_title()
    ax.figure.savefig(tmp_path / "map.png")
    assert (tmp_path / "map.png").stat().st_size > 1000
