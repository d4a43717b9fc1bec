"""Draw one recorded episode: field, target and enemy paths, UAV tracks, attack circles.

Drawn on the Agg canvas without pyplot, so importing this module leaves the user's
matplotlib backend and open figures alone.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from uavdef_jax.env.reward import OUTCOME_NAMES
from uavdef_jax.evaluation.rollouts import Trajectory
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES


def draw_trajectory(ax: Axes, trajectory: Trajectory, title: str = "") -> None:
    """Draw `trajectory` top-down on `ax`, its last frame marked (an unfinished one too).

    The field's border, each UAV's track from its start (dot) with its shots (x)
    and its attack circle at its last position, the enemy's path (red, star at
    its last position) and the target's (blue, square); the title gives the
    outcome so far, the number of steps and the guidance law.
    """
    size = trajectory.field_size
    ax.add_patch(Rectangle((0, 0), size, size, fill=False, lw=2, color="black"))
    colors = matplotlib.colormaps["viridis_r"]
    num_uavs = trajectory.uav_pos.shape[1]
    for i in range(num_uavs):
        track = trajectory.uav_pos[:, i]
        color = colors(i / max(num_uavs - 1, 1))
        ax.plot(track[:, 0], track[:, 1], color=color, lw=1.2)
        ax.plot(*track[0], "o", color=color, ms=4)
        ax.add_patch(Circle(tuple(track[-1]), trajectory.attack_radius, color=color,
                            alpha=0.15, lw=0))
        shots = trajectory.fired[:, i]
        ax.plot(track[shots, 0], track[shots, 1], "x", color=color, ms=5)
    ax.plot(trajectory.enemy_pos[:, 0], trajectory.enemy_pos[:, 1], "r-", lw=2, label="enemy")
    ax.plot(*trajectory.enemy_pos[-1], "r*", ms=12)
    ax.plot(trajectory.target_pos[:, 0], trajectory.target_pos[:, 1], "b-", lw=2,
            label="target")
    ax.plot(*trajectory.target_pos[-1], "bs", ms=8)
    ax.plot([], [], "k-", lw=1.2, label=f"{num_uavs} UAVs (x: shots)")
    outcome = OUTCOME_NAMES[trajectory.outcome].replace("_", " ")
    guidance = GUIDANCE_NAMES[trajectory.guidance].replace("_", " ")
    steps = trajectory.uav_pos.shape[0] - 1
    ax.set_title(f"{title}{outcome} after {steps} steps ({guidance})")
    ax.set_xlim(-2, size + 2)
    ax.set_ylim(-2, size + 2)
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8)


def plot_trajectory(trajectory: Trajectory, path: str | Path, title: str = "") -> Path:
    """Save a top-down picture of `trajectory` to `path` (PNG or any matplotlib format)."""
    fig = Figure(figsize=(6.4, 6.4))
    FigureCanvasAgg(fig)
    draw_trajectory(fig.add_subplot(), trajectory, title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    return path


def trajectory_image(trajectory: Trajectory, size_px: int = 480, title: str = "") -> np.ndarray:
    """The picture of `plot_trajectory` as an RGB array, uint8 [size_px, size_px, 3]."""
    dpi = 80
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.06, top=0.93)
    draw_trajectory(fig.add_subplot(), trajectory, title)
    canvas.draw()
    return np.array(canvas.buffer_rgba())[..., :3]
