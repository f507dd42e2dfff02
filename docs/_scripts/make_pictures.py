"""Draw the pictures of the docs pages (the built-in maps) into docs/images/.

    .venv/bin/python docs/_scripts/make_pictures.py

Each picture is one room of a freshly reset MultiRobotNavEnv (seed 0): robots with their
heading tick, their goals (crosses of the same colour) and their lidar rays.
"""

from pathlib import Path

from torchrl_gdq.envs import MultiRobotNavEnv, render_env, save_png

OUT = Path(__file__).resolve().parents[1] / "images"

for name in ("train", "test"):
    env = MultiRobotNavEnv(num_envs=1, n_robots=4, map=name, seed=0)
    env.reset()
    path = save_png(render_env(env, lidar=True, size=420), OUT / f"map-{name}.png")
    print(path)
