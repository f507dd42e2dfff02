"""Rendering of navigation rooms to RGB arrays, PNG files and animated GIFs.

Uses matplotlib's Agg canvas directly (no pyplot, no global state, no display) and Pillow
for the files. The room is drawn to scale: walls and boxes grey, circles darker grey,
segments black, each robot a coloured disc with a heading tick, its goal a cross of the same
colour and, optionally, its lidar rays from the robot centre to where they stop.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from torchrl_gdq.envs.lidar import N_RAYS, decode_lidar
from torchrl_gdq.envs.maps import Map

__all__ = ["render_env", "render_frame", "save_gif", "save_png", "save_rollout"]

_COLORS = [
    "#1f77b4",
    "#d62728",
    "#2ca02c",
    "#ff7f0e",
    "#9467bd",
    "#17becf",
    "#e377c2",
    "#8c564b",
    "#bcbd22",
    "#7f7f7f",
]


def render_frame(
    map: Map,
    pos: np.ndarray | torch.Tensor,
    theta: np.ndarray | torch.Tensor,
    goal: np.ndarray | torch.Tensor | None = None,
    ranges: np.ndarray | torch.Tensor | None = None,
    ray_angles: np.ndarray | torch.Tensor | None = None,
    *,
    robot_radius: float = 0.105,
    size: int = 480,
    title: str | None = None,
    collided: np.ndarray | torch.Tensor | None = None,
) -> np.ndarray:
    """Draws one room; returns an RGB ``uint8`` array ``[size, size, 3]``.

    Args:
        map: the room.
        pos, theta: ``[N, 2]`` robot positions and ``[N]`` headings (radians).
        goal: ``[N, 2]`` goals (optional).
        ranges, ray_angles: ``[N, K]`` lidar ranges (metres) and ``[K]`` ray angles relative
            to the heading; rays are drawn when both are given.
        collided: ``[N]`` bools; a crashed robot is drawn with a black rim.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle as CirclePatch
    from matplotlib.patches import Polygon, Rectangle

    pos, theta = _np(pos), _np(theta)
    goal = None if goal is None else _np(goal)
    dpi = 100
    fig = Figure(figsize=(size / dpi, size / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.96 if title is None else 0.9))
    x0, y0, x1, y1 = map.bounds
    pad = 0.08
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=9)
    ax.add_patch(
        Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="#fbfbf8", edgecolor="#444444", linewidth=3)
    )
    for b in map.all_boxes():
        ax.add_patch(
            Polygon(
                b.corners(), closed=True, facecolor="#9a9a9a", edgecolor="#555555", linewidth=0.8
            )
        )
    for c in map.circles:
        ax.add_patch(
            CirclePatch(c.center, c.radius, facecolor="#6f6f6f", edgecolor="#444444", linewidth=0.8)
        )
    for s in map.segments:
        ax.plot([s.a[0], s.b[0]], [s.a[1], s.b[1]], color="black", linewidth=1.5)
    if ranges is not None and ray_angles is not None:
        ranges, ray_angles = _np(ranges), _np(ray_angles)
        for i in range(pos.shape[0]):
            a = theta[i] + ray_angles
            ex = pos[i, 0] + ranges[i] * np.cos(a)
            ey = pos[i, 1] + ranges[i] * np.sin(a)
            col = _COLORS[i % len(_COLORS)]
            for k in range(a.shape[0]):
                ax.plot(
                    [pos[i, 0], ex[k]], [pos[i, 1], ey[k]], color=col, alpha=0.25, linewidth=0.6
                )
            ax.scatter(ex, ey, s=3, color=col, alpha=0.8, linewidths=0)
    crashed = (
        np.zeros(pos.shape[0], dtype=bool)
        if collided is None
        else _np(collided).astype(bool).reshape(-1)
    )
    for i in range(pos.shape[0]):
        col = _COLORS[i % len(_COLORS)]
        if goal is not None:
            ax.plot(goal[i, 0], goal[i, 1], marker="x", color=col, markersize=8, markeredgewidth=2)
            ax.add_patch(
                CirclePatch(
                    tuple(goal[i]), 0.10, fill=False, edgecolor=col, linewidth=0.8, linestyle="--"
                )
            )
        ax.add_patch(
            CirclePatch(
                tuple(pos[i]),
                robot_radius,
                facecolor=col,
                edgecolor="black" if crashed[i] else "white",
                linewidth=2.0 if crashed[i] else 1.0,
                zorder=5,
            )
        )
        hx = pos[i, 0] + robot_radius * math.cos(theta[i])
        hy = pos[i, 1] + robot_radius * math.sin(theta[i])
        ax.plot([pos[i, 0], hx], [pos[i, 1], hy], color="white", linewidth=2, zorder=6)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3]).copy()


def render_env(
    env: EnvBase,
    env_index: int = 0,
    *,
    lidar: bool = True,
    size: int = 480,
    title: str | None = None,
) -> np.ndarray:
    """Draws room ``env_index`` of a :class:`~torchrl_gdq.envs.MultiRobotNavEnv` as it is now
    (lidar from its last observation: ranges clipped to the sensor's range).

    Example:
        >>> from torchrl_gdq.envs import MultiRobotNavEnv, save_png
        >>> env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
        >>> _ = env.reset()
        >>> frame = render_env(env, size=120)
        >>> frame.shape, frame.dtype.name  # an RGB image
        ((120, 120, 3), 'uint8')
        >>> save_png(frame, "room.png").name
        'room.png'
    """
    i = int(env_index)
    if not 0 <= i < env.num_envs:
        raise IndexError(f"env_index {env_index} out of range for num_envs={env.num_envs}")
    ranges = decode_lidar(env.obs[i, :, :N_RAYS], env.lidar_encoding) if lidar else None
    if title is None:
        title = f"{env.map.name} | env {i} | step {int(env.t[i])}"
    return render_frame(
        env.map,
        env.pos[i],
        env.theta[i],
        env.goal[i],
        ranges,
        env.lidar.angles if lidar else None,
        robot_radius=env.robot_radius,
        size=size,
        title=title,
        collided=env.pending_respawn[i],
    )


def save_png(frame: np.ndarray, path: str | Path) -> Path:
    """Writes an RGB array to a PNG file."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(path, format="PNG")
    return path


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 20.0) -> Path:
    """Writes RGB arrays to an animated GIF (looping)."""
    from PIL import Image

    if not frames:
        raise ValueError("save_gif needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=max(1, int(round(1000 / fps))),
        loop=0,
        optimize=False,
    )
    return path


def save_rollout(
    env: EnvBase,
    path: str | Path,
    steps: int = 200,
    policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
    *,
    env_index: int = 0,
    every: int = 1,
    fps: float | None = None,
    lidar: bool = True,
    size: int = 360,
    reset: bool = True,
) -> Path:
    """Runs ``policy`` (random actions if ``None``) for ``steps`` steps in a
    :class:`~torchrl_gdq.envs.MultiRobotNavEnv` and writes room ``env_index`` as an animated GIF (``.gif``) or its last frame as a PNG (``.png``).

    Each frame shows the state right after a step (a crashed robot with a black rim, before
    it is respawned as a Collector would: ``maybe_reset``).

    Example:
        >>> from torchrl_gdq.envs import MultiRobotNavEnv
        >>> env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
        >>> save_rollout(env, "rollout.gif", steps=4, size=96).suffix  # random actions
        '.gif'
    """
    from torchrl.envs.utils import step_mdp

    path = Path(path)
    td = env.reset() if reset else env.current()
    frames = [render_env(env, env_index, lidar=lidar, size=size)]
    for t in range(steps):
        if policy is None:
            td = env.rand_action(td)
        else:
            td = policy(td)
        td = env.step(td)
        if (t + 1) % every == 0:
            frames.append(render_env(env, env_index, lidar=lidar, size=size))
        td = env.maybe_reset(step_mdp(td, keep_other=True))
    if path.suffix.lower() == ".png":
        return save_png(frames[-1], path)
    return save_gif(frames, path, fps=fps if fps is not None else 20.0 / every)


def _np(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().to("cpu", torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)
