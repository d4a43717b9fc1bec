"""Animate one recorded episode as a GIF: moving target, enemy, UAVs with trails and shots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from uavdef_jax.env.reward import OUTCOME_NAMES
from uavdef_jax.evaluation.rollouts import Trajectory
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES


def frame_indices(num_steps: int, max_frames: int) -> np.ndarray:
    """Indices [F] into the T + 1 = `num_steps` recorded frames, evenly spread.

    F = min(max_frames, num_steps); the first (reset) and last frames are kept.
    """
    if max_frames < 2:
        raise ValueError(f"max_frames={max_frames} must be >= 2")
    count = min(max_frames, num_steps)
    return np.linspace(0, num_steps - 1, count).round().astype(int)


def shots_between(fired: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Bool [F, N]: UAV i fired in a step after the previous shown frame, up to frame f.

    `fired` is the trajectory's [T + 1, N] shot flags; subsampling must not hide shots.
    """
    counts = np.concatenate([np.zeros((1, fired.shape[1]), int), np.cumsum(fired, axis=0)])
    previous = np.concatenate([[-1], frames[:-1]])
    return counts[frames + 1] > counts[previous + 1]


def animate_trajectory(trajectory: Trajectory, path: str | Path, fps: int = 10,
                       max_frames: int = 100, trail: int = 15, dpi: int = 70,
                       title: str = "") -> Path:
    """Write `trajectory` as an animated GIF at `path` (Pillow writer); returns the path.

    Shows the field, the target and enemy with their paths so far, each UAV
    with its last `trail` recorded steps and its attack circle; a UAV that
    fired since the previous frame is marked with a red cross and a red circle.
    At most `max_frames` frames (`frame_indices`) at `fps` frames per second.
    """
    frames = frame_indices(trajectory.uav_pos.shape[0], max_frames)
    shots = shots_between(trajectory.fired, frames)
    num_uavs = trajectory.uav_pos.shape[1]
    size = trajectory.field_size
    fig = Figure(figsize=(5.0, 5.0))  # fixed margins: a layout engine per frame is slow
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.06, top=0.93)
    ax.add_patch(Rectangle((0, 0), size, size, fill=False, lw=2, color="black"))
    ax.set_xlim(-2, size + 2)
    ax.set_ylim(-2, size + 2)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    circles = [ax.add_patch(Circle((0, 0), trajectory.attack_radius,
                                   fc=to_rgba("tab:blue", 0.15), lw=0))
               for _ in range(num_uavs)]
    trails = [ax.plot([], [], color="tab:blue", lw=1.0)[0] for _ in range(num_uavs)]
    uavs = ax.plot([], [], "o", color="tab:blue", ms=4, label=f"{num_uavs} UAVs")[0]
    fired = ax.plot([], [], "x", color="red", ms=8, mew=2, label="shot")[0]
    target_path = ax.plot([], [], "b-", lw=1.5)[0]
    target = ax.plot([], [], "bs", ms=7, label="target")[0]
    enemy_path = ax.plot([], [], "r-", lw=1.5)[0]
    enemy = ax.plot([], [], "r*", ms=12, label="enemy")[0]
    ax.legend(loc="upper left", fontsize=7)
    guidance = GUIDANCE_NAMES[trajectory.guidance].replace("_", " ")
    outcome = OUTCOME_NAMES[trajectory.outcome].replace("_", " ")
    last = int(frames[-1])

    def draw(index: int):
        step = int(frames[index])
        positions = trajectory.uav_pos[step]
        for i, (circle, line) in enumerate(zip(circles, trails, strict=True)):
            track = trajectory.uav_pos[max(step - trail, 0):step + 1, i]
            line.set_data(track[:, 0], track[:, 1])
            circle.center = tuple(positions[i])
            circle.set_edgecolor("red" if shots[index, i] else "none")
            circle.set_linewidth(1.5 if shots[index, i] else 0)
        uavs.set_data(positions[:, 0], positions[:, 1])
        fired.set_data(positions[shots[index], 0], positions[shots[index], 1])
        for line, marker, track in ((target_path, target, trajectory.target_pos),
                                    (enemy_path, enemy, trajectory.enemy_pos)):
            line.set_data(track[:step + 1, 0], track[:step + 1, 1])
            marker.set_data(track[step:step + 1, 0], track[step:step + 1, 1])
        status = outcome if step == last else "running"
        ax.set_title(f"{title}step {step}/{last} ({guidance}): {status}", fontsize=9)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, path, dpi):
        for index in range(len(frames)):
            draw(index)
            writer.grab_frame()
    return path
