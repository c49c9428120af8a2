"""Figures: the hybrid state map (the paper's Figure 6) and performance profiles.

Needs matplotlib (the ``plot`` extra). Functions draw on a given or new axes and
return it; they never show or print.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import torch

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

    from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer

__all__ = ["plot_performance_profile", "plot_state_map", "save_figure"]

_ACTION_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def plot_state_map(
    quantizer: HybridStateQuantizer,
    ax: Axes | None = None,
    *,
    greedy_action: torch.Tensor | None = None,
    action_names: Sequence[str] | None = None,
    d_limits: tuple[float, float] | None = None,
    run: int = 0,
) -> Axes:
    """Draws the cells: ``x_left`` horizontal, ``d'`` vertical on a log axis.

    Initial (static) cells are outlined with solid lines, cells created by
    splitting with dashed lines, as in the paper's Figure 6. With
    ``greedy_action`` (``[num_cells]`` ints) cells are filled by colour.

    A negative ``greedy_action`` leaves that cell unfilled (e.g. never visited).

    ``d'`` runs on a symmetric-log axis (linear below 1 px, logarithmic above),
    since it can be 0 or slightly negative. Cell edges are drawn at the grid's
    half-integers: a cell covering ``d' = 4 .. 7`` spans ``3.5 .. 7.5``.

    Args:
        quantizer: the map (a quantizer or a :class:`~torchrl_stereonav.statemap.HybridStateMap`).
        ax: axes to draw on (a new figure's if None).
        greedy_action: optional per-cell action to colour the cells by.
        action_names: legend labels of the actions.
        d_limits: ``d'`` range shown; default: ``-1`` to the largest finite edge x 2.
        run: which run's map, for a map of runs.

    Examples:
        >>> import matplotlib
        >>> matplotlib.use("Agg")
        >>> from torchrl_stereonav.transforms import HybridStateQuantizer
        >>> ax = plot_state_map(HybridStateQuantizer(10, 7))
        >>> len(ax.patches)
        70
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 5))
    cells = getattr(quantizer, "map", quantizer)
    low, high = d_limits if d_limits is not None else (-1.0, 2.0 * max(cells.d_edges or [8]))
    boxes = cells.run_boxes(run).cpu().tolist()
    parents = cells.run_parents(run).cpu()
    split_family = set()
    for cell in range(len(boxes)):
        if int(parents[cell]) >= 0:
            split_family.update((cell, int(parents[cell])))
    for cell, (x0, x1, d0, d1) in enumerate(boxes):
        bottom = max(d0 + cells.d_low - 0.5, low)
        top = min(d1 + cells.d_low - 0.5, high)
        face = "none"
        if greedy_action is not None and int(greedy_action[cell]) >= 0:
            face = _ACTION_COLOURS[int(greedy_action[cell]) % len(_ACTION_COLOURS)]
        ax.add_patch(
            Rectangle(
                (x0 - 0.5, bottom),
                x1 - x0,
                top - bottom,
                facecolor=face,
                alpha=1.0 if greedy_action is None else 0.45,
                edgecolor="black",
                linestyle="--" if cell in split_family else "-",
                linewidth=0.8 if cell in split_family else 1.2,
            )
        )
    ax.set_xlim(-0.5, cells.image_width - 0.5)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(low, high)
    ax.set_xlabel("x_left (px)")
    ax.set_ylabel("pseudo-disparity d' (px, log)")
    created = len(boxes) - cells.initial_cells
    ax.set_title(f"state map: {cells.initial_cells} initial cells, {created} created by splits")
    if greedy_action is not None:
        names = action_names or [f"action {a}" for a in range(len(_ACTION_COLOURS))]
        handles = [Patch(facecolor=c, alpha=0.45, label=n) for c, n in zip(_ACTION_COLOURS, names)]
        ax.legend(handles=handles, loc="upper right", fontsize="small")
    return ax


def plot_performance_profile(scores: dict[str, Sequence[float]], ax: Axes | None = None, *,
                             thresholds: Sequence[float] | None = None, xlabel: str = "score") -> Axes:
    """rliable's performance profile: per method, the fraction of its runs whose score is
    above each threshold (:func:`~torchrl_stereonav.stats.performance_profile`), a step
    curve; ``scores`` maps a method's name to its runs' scores. Thresholds default to 101
    points over the scores' range."""
    import matplotlib.pyplot as plt

    from torchrl_stereonav.stats import performance_profile

    if not scores:
        raise ValueError("scores must name at least one method")
    if thresholds is None:
        everything = [float(v) for values in scores.values() for v in values]
        low, high = min(everything + [0.0]), max(everything + [1.0])
        thresholds = [low + (high - low) * i / 100 for i in range(101)]
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4))
    for name, values in scores.items():
        ax.step(thresholds, performance_profile(values, thresholds), where="post", label=f"{name} ({len(values)} runs)")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs with score > threshold")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def save_figure(figure, path) -> None:
    """Lays out, writes (PNG, 120 dpi) and closes a matplotlib figure."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
