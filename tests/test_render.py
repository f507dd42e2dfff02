"""Rendering: RGB arrays, PNG and GIF files."""

import numpy as np
import pytest
import torch
from PIL import Image

from torchrl_gdq.envs import Map, MultiRobotNavEnv, render_frame, save_gif, save_png, save_rollout


def colours(frame):
    return {tuple(c) for c in frame.reshape(-1, 3)[::7].tolist()}


def test_render_env_rgb_array():
    env = MultiRobotNavEnv(num_envs=2, n_robots=4, map="test", seed=0)
    env.reset()
    frame = env.render(env_index=1)
    assert frame.dtype == np.uint8 and frame.shape == (480, 480, 3)
    assert len(colours(frame)) > 20  # room, obstacles, robots, rays
    # the robots' colours are there (robot 0 blue, robot 1 red)
    flat = frame.reshape(-1, 3).astype(int)
    assert (np.abs(flat - [31, 119, 180]).sum(1) < 30).any()
    assert (np.abs(flat - [214, 39, 40]).sum(1) < 30).any()
    assert not np.array_equal(frame, env.render(env_index=0))
    with pytest.raises(IndexError):
        env.render(env_index=2)


def test_render_draws_the_same_rays_whatever_the_lidar_encoding():
    frames = []
    for encoding in ("range", "inverse"):
        env = MultiRobotNavEnv(num_envs=1, n_robots=3, seed=2, lidar_encoding=encoding)
        env.reset()
        frames.append(env.render().astype(int))
    assert np.abs(frames[0] - frames[1]).max() <= 1  # float rounding of the decoded ranges


def test_render_frame_draws_where_the_robot_is():
    m = Map.get("train")
    a = render_frame(m, torch.tensor([[-2.0, -2.0]]), torch.tensor([0.0]), size=200)
    b = render_frame(m, torch.tensor([[2.0, 2.0]]), torch.tensor([0.0]), size=200)
    # bottom-left quadrant differs between the two frames, not the whole picture
    diff = np.abs(a.astype(int) - b.astype(int)).sum(-1) > 0
    assert diff[150:, :50].any() and diff[:50, 150:].any()
    assert diff.mean() < 0.05


def test_png_and_gif_files(tmp_path):
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    env.reset()
    png = save_png(env.render(), tmp_path / "room.png")
    with Image.open(png) as im:
        assert im.size == (480, 480) and im.mode == "RGB"
    f = env.render(size=120)
    frames = [f, 255 - f, f]  # (Pillow merges identical consecutive frames)
    gif = save_gif(frames, tmp_path / "x.gif", fps=10)
    with Image.open(gif) as im:
        assert im.n_frames == 3
    out = save_rollout(env, tmp_path / "roll.gif", steps=6, every=2, size=120)
    with Image.open(out) as im:
        assert im.n_frames == 4  # the reset frame and one every 2 steps
    last = save_rollout(env, tmp_path / "last.png", steps=2, size=120)
    assert Image.open(last).size == (120, 120)
    with pytest.raises(ValueError):
        save_gif([], tmp_path / "none.gif")
