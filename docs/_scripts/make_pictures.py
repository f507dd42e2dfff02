"""Draw the pictures of the docs pages into docs/images/.

    .venv/bin/python docs/_scripts/make_pictures.py                 # the built-in maps
    .venv/bin/python docs/_scripts/make_pictures.py --run RUN_DIR   # and a trained run's

The map pictures are one room of a freshly reset MultiRobotNavEnv (seed 0, 4 robots): robots
with their heading tick, their goals (crosses of the same colour) and their lidar rays. With
``--run`` (a run folder of ``examples/navigation_gdq.py``), also its learning curve
(``learning-curve.png``) and a greedy rollout of its latest checkpoint on the unseen `test` map
(``robots-unseen.gif``: 240 px, every fourth step of 320 at twice real time, 32 colours,
under 2 MB).
"""

import argparse
import shutil
from pathlib import Path

from PIL import Image, ImageSequence

from torchrl_gdq.envs import MultiRobotNavEnv, render_env, save_png, save_rollout
from torchrl_gdq.train import builders
from torchrl_gdq.train.evaluate import load_policy

OUT = Path(__file__).resolve().parents[1] / "images"


def draw_maps() -> None:
    for name in ("train", "test"):
        env = MultiRobotNavEnv(num_envs=1, n_robots=4, map=name, seed=0)
        env.reset()
        print(save_png(render_env(env, lidar=True, size=420), OUT / f"map-{name}.png"))


def shrink_gif(path: Path, colours: int = 32) -> Path:
    """Rewrite a GIF with one palette of ``colours`` colours and no dithering (smaller)."""
    source = Image.open(path)
    frames = [f.convert("RGB") for f in ImageSequence.Iterator(source)]
    palette = frames[0].quantize(colors=colours, dither=Image.Dither.NONE)
    frames = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    duration = source.info.get("duration", 100)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=duration, loop=0,
                   optimize=True)  # fmt: skip
    return path


def draw_run(run: Path, steps: int = 320, size: int = 240) -> None:
    print(shutil.copyfile(run / "learning_curve.png", OUT / "learning-curve.png"))
    cfg, policy = load_policy(run)
    env = builders.make_env(cfg, train=False, map="test", num_envs=1)
    gif = save_rollout(env, OUT / "robots-unseen.gif", steps, policy, every=4, fps=10, size=size)
    print(shrink_gif(gif))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, help="a trained run folder (its latest checkpoint)")
    args = parser.parse_args()
    draw_maps()
    if args.run is not None:
        draw_run(args.run)
