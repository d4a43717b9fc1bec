"""Draw one recorded episode: field, target and enemy paths, UAV tracks, attack circles."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from uavdef_jax.env.reward import OUTCOME_NAMES  # noqa: E402
from uavdef_jax.evaluation.rollouts import Trajectory  # noqa: E402
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES  # noqa: E402


def plot_trajectory(trajectory: Trajectory, path: str | Path, title: str = "") -> Path:
    """Save a top-down picture of `trajectory` to `path` (PNG or any matplotlib format)."""
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    size = trajectory.field_size
    ax.add_patch(Rectangle((0, 0), size, size, fill=False, lw=2, color="black"))
    colors = plt.cm.viridis_r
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
