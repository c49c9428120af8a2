"""Figure 5: the scene from above and the stereo images the robot sees.

Draws the arena with the robot, its field of view, the catch zone and the
target (a), and the simulated left (b) and right (c) images from the env's
pixels, with the measured x_left / x_right marked. Writes config.json,
results.json (``runs``: per seed of ``--seeds``, the physical state and the width
recovered by eq. 6), the TorchRL CSV logs and scene.png (scene_seed{s}.png with
several seeds) to ``--out``.

    python recipes/scene.py --out runs/scene
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from torchrl_stereonav import StereoNavConfig, StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import RunOptions, config_to_dict, run_main, start_run, write_json  # noqa: E402
from torchrl_stereonav.config import check_seeds  # noqa: E402
from torchrl_stereonav.plotting import save_figure  # noqa: E402
from torchrl_stereonav.stats import summary_line  # noqa: E402
from torchrl_stereonav.geometry import estimate_width, pseudo_disparity_model  # noqa: E402


@dataclass
class Config(RunOptions):
    """Figure 5 settings (each field is a command-line option)."""

    out: Path = field(default=Path("runs/scene"), metadata={"help": "output directory"})
    pose: tuple[float, ...] = field(default=(1.1, 1.4, 0.45), metadata={"help": "robot x y heading"})
    seeds: tuple[int, ...] = field(default=(0,), metadata={
        "help": "env seeds, one scene each (they draw the target with --env.random-target; else every scene is alike)"})
    env: StereoNavConfig = field(default_factory=StereoNavConfig, metadata={"help": "the task"})

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        if len(self.pose) != 3:
            raise ValueError(f"pose must be three numbers (x y heading), got {self.pose}")
        # The env says whether the target is wholly in view from it (before anything is written).
        for seed in self.seeds:
            StereoNavEnv(self.env, seed=seed).reset(TensorDict({"start_pose": torch.tensor(self.pose, dtype=torch.float64)}, []),
                                                    set_state=True)  # fmt: skip


def scene(config: Config, seed: int, path: Path) -> dict:
    """Seed ``seed``'s scene drawn to ``path`` (unless ``--no-figures``); returns its figures."""
    env = StereoNavEnv(config.env.replace(from_pixels=True), seed=seed)
    pose = torch.tensor(config.pose, dtype=torch.float64)
    td = env.reset(TensorDict({"start_pose": pose}, []), set_state=True)
    cfg, rig = env.config, env.rig

    fig = plt.figure(figsize=(12, 4.2))
    ax = fig.add_subplot(1, 3, 1)
    ax.add_patch(Rectangle((0, 0), cfg.arena_size, cfg.arena_size, fill=False, linewidth=1.5))
    x, y, heading = pose.tolist()
    half_fov = math.radians(cfg.hfov_deg) / 2
    reach = 1.2 * cfg.arena_size
    wedge = [(x, y)] + [(x + reach * math.cos(heading + s * half_fov), y + reach * math.sin(heading + s * half_fov))
                        for s in (1, -1)]  # fmt: skip
    ax.add_patch(Polygon(wedge, closed=True, alpha=0.12, color="tab:blue", label="field of view"))
    forward, right = (math.cos(heading), math.sin(heading)), (math.sin(heading), -math.cos(heading))
    corners = [
        (x + d * forward[0] + s * right[0], y + d * forward[1] + s * right[1])
        for d, s in ((cfg.catch_min_distance, -cfg.catch_half_width), (cfg.catch_max_distance, -cfg.catch_half_width),
                     (cfg.catch_max_distance, cfg.catch_half_width), (cfg.catch_min_distance, cfg.catch_half_width))
    ]  # fmt: skip
    ax.add_patch(Polygon(corners, closed=True, color="tab:green", alpha=0.5, label="catch zone"))
    ax.add_patch(Circle((x, y), 0.08, color="tab:gray", label="robot"))
    ax.arrow(x, y, 0.25 * forward[0], 0.25 * forward[1], width=0.015, color="k")
    tx, ty = td["target_position"].tolist()
    ax.plot([tx], [ty], "ko", markersize=6, label="target")
    ax.set_xlim(-0.1, cfg.arena_size + 0.1)
    ax.set_ylim(-0.1, cfg.arena_size + 0.1)
    ax.set_aspect("equal")
    ax.set_title("(a) arena, 4 x 4 m")
    ax.legend(loc="upper left", fontsize="small")
    for i, (key, column, title) in enumerate(
        (("pixels_left", "x_left", "(b) left image"), ("pixels_right", "x_right", "(c) right image"))
    ):
        axi = fig.add_subplot(1, 3, i + 2)
        axi.imshow(td[key].numpy(), vmin=0, vmax=255)
        axi.axvline(int(td[column]), color="tab:red", linewidth=0.8)
        axi.set_title(f"{title}: {column} = {int(td[column])}")
        axi.set_xlabel("column (px)")
    if config.figures:
        save_figure(fig, path)
    else:
        plt.close(fig)

    depth = rig.focal * rig.baseline / float(td["disparity"])
    return {
        "seed": seed,
        "pose": config.pose,
        "target_position": [tx, ty],
        "x_left": int(td["x_left"]),
        "x_right": int(td["x_right"]),
        "pseudo_disparity": int(td["pseudo_disparity"]),
        "pseudo_disparity_eq4": pseudo_disparity_model(rig, cfg.target_width, depth),
        "disparity": float(td["disparity"]),
        "target_distance_m": depth,
        "width_estimate_eq6_m": float(
            estimate_width(rig.baseline, td["disparity"].double(), td["pseudo_disparity"].double())
        ),
        "target_width_m": cfg.target_width,
        "focal_px": rig.focal,
    }


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="scene",
                                        resumable=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    started = time.perf_counter()
    runs = []
    for seed in config.seeds:
        name = "scene.png" if len(config.seeds) == 1 else f"scene_seed{seed}.png"
        runs.append(scene(config, seed, config.out / name))
        prefix = f"seed{seed}/" if len(config.seeds) > 1 else ""
        for key in ("x_left", "x_right", "pseudo_disparity", "disparity"):
            logger.log_scalar(f"{prefix}scene/{key}", float(runs[-1][key]), step=0)
    results = {"runs": runs, "wall_seconds": time.perf_counter() - started}
    write_json(config.out / "results.json", results)
    run_dir.complete()
    first = runs[0]
    print(summary_line({"x_left": (first["x_left"], "d"), "x_right": (first["x_right"], "d"),
                        "d'": (first["pseudo_disparity"], "d"), "width by eq. 6 (m)": (first["width_estimate_eq6_m"], ".4f")},
                       seeds=len(runs), seconds=results["wall_seconds"]) + (" (the first seed)" if len(runs) > 1 else ""))  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
