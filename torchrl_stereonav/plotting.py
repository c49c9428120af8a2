"""Figures: the hybrid state map (the paper's Figure 6), performance profiles, the greedy
paths of a learnt policy beside the oracle's, and an animation of one test episode.

Needs matplotlib (the ``plot`` extra). Functions draw on a given or new axes and
return it; they never show or print.
"""

from __future__ import annotations

import math

from typing import TYPE_CHECKING, Sequence

import torch

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

    from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer

__all__ = ["animate_test", "plot_paths", "plot_performance_profile", "plot_state_map", "save_figure"]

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


def _arena(ax: Axes, arena_size: float, target) -> None:
    ax.set_xlim(0, arena_size)
    ax.set_ylim(0, arena_size)
    ax.set_aspect("equal")
    ax.plot([target[0]], [target[1]], marker="s", color="black", markersize=7, label="target")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def plot_paths(arena_size: float, target, paths: torch.Tensor, oracle: torch.Tensor | None = None,
               ax: Axes | None = None, *, label: str = "greedy policy") -> Axes:  # fmt: skip
    """Paths ``[S, T, 3]`` of poses (x, y, heading; NaN after a path ends, as
    :func:`~torchrl_stereonav.training.replay` gives them) over the arena, one colour
    per start, each start's heading an arrow; ``oracle`` (the same starts) dashed."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 5.5))
    _arena(ax, arena_size, target)
    colours = plt.get_cmap("tab10")
    for i in range(paths.shape[0]):
        colour = colours(i % 10)
        xy = paths[i, :, :2].numpy()
        ax.plot(xy[:, 0], xy[:, 1], "-", color=colour, linewidth=1.4, marker=".", markersize=3,
                label=label if i == 0 else None)  # fmt: skip
        x, y, heading = (float(v) for v in paths[i, 0])
        ax.annotate("", xy=(x + 0.25 * math.cos(heading), y + 0.25 * math.sin(heading)), xytext=(x, y),
                    arrowprops=dict(arrowstyle="->", color=colour))  # fmt: skip
        if oracle is not None:
            oxy = oracle[i, :, :2].numpy()
            ax.plot(oxy[:, 0], oxy[:, 1], "--", color=colour, linewidth=1.0, alpha=0.8,
                    label="oracle (shortest plan)" if i == 0 else None)  # fmt: skip
    ax.legend(fontsize="small", loc="upper right")
    return ax


def animate_test(arena_size: float, target, path, path_file, *, fps: int = 4, dpi: int = 72, title: str = "") -> None:
    """Writes a GIF (matplotlib's pillow writer) of one test: the arena with the robot's
    path so far, beside the left and right camera images, one frame per step. ``path``
    is one start's :func:`~torchrl_stereonav.training.replay` with ``from_pixels``
    (``[T + 1]``: ``pose``, ``pixels_left``, ``pixels_right``, ``lost``, ``caught``);
    frames stop at the catch or the last step. Drawing takes about 0.3 s a frame on a
    2-core CPU."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    pose = path["pose"]
    frames = int((~torch.isnan(pose[:, 0])).sum())
    fig = plt.figure(figsize=(10, 4.2))
    arena = fig.add_subplot(1, 3, 1)
    left, right = fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)
    _arena(arena, arena_size, target)
    arena.set_xticks([0, arena_size / 2, arena_size])  # text is most of a frame's drawing time
    arena.set_yticks([0, arena_size / 2, arena_size])
    (trail,) = arena.plot([], [], "-", color="tab:blue", marker=".", markersize=3)
    (robot,) = arena.plot([], [], marker="o", color="tab:red")
    (facing,) = arena.plot([], [], "-", color="tab:red")
    views = [ax.imshow(path[key][0].numpy()) for ax, key in ((left, "pixels_left"), (right, "pixels_right"))]
    for ax, name in ((left, "left camera"), (right, "right camera")):
        ax.set_title(name, fontsize="small")
        ax.set_xticks([])
        ax.set_yticks([])

    def draw(t):
        xy = pose[: t + 1, :2].numpy()
        trail.set_data(xy[:, 0], xy[:, 1])
        x, y, heading = (float(v) for v in pose[t])
        robot.set_data([x], [y])
        facing.set_data([x, x + 0.2 * math.cos(heading)], [y, y + 0.2 * math.sin(heading)])
        for view, key in zip(views, ("pixels_left", "pixels_right")):
            view.set_data(path[key][t].numpy())
        state = "caught" if bool(path["caught"][t]) else ("lost: undone" if bool(path["lost"][t]) else "")
        arena.set_title(f"{title} step {t} {state}".strip(), fontsize="small")
        return (trail, robot, facing, *views)

    animation = FuncAnimation(fig, draw, frames=frames, blit=False)
    animation.save(path_file, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)


def save_figure(figure, path) -> None:
    """Lays out, writes (PNG, 120 dpi) and closes a matplotlib figure."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
