"""Define a navigation map as a dict, validate it, render it, train on it, evaluate on it.

The tutorial that walks through it is docs/tutorials/custom-map.md.

    python examples/custom_map.py            # GDQ, 2 robots, 60 s of training on the new map
    python examples/custom_map.py --quick    # a few seconds: checks every step runs
"""

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("WANDB_MODE", "offline")

from torchrl_gdq.cli import format_table  # noqa: E402
from torchrl_gdq.envs import Map, MapError, MultiRobotNavEnv, render_env, save_png  # noqa: E402
from torchrl_gdq.train import Trainer, evaluate_checkpoint, load_config  # noqa: E402
from torchrl_gdq.train.run_folder import default_run_name  # noqa: E402

# A 4 m x 3 m room split by a wall with a 0.8 m door, a box and a pillar on either side.
# Lengths in metres, angles in degrees; the format is the docstring of torchrl_gdq.envs.maps.
TWO_ROOMS = {
    "name": "two_rooms",
    "bounds": [-2.0, -1.5, 2.0, 1.5],  # room interior: xmin, ymin, xmax, ymax
    "walls": [  # thick segments from a to b
        {"a": [0.0, 1.5], "b": [0.0, 0.4], "thickness": 0.1},
        {"a": [0.0, -1.5], "b": [0.0, -0.4], "thickness": 0.1},
    ],
    "boxes": [{"center": [-1.0, 0.6], "size": [0.4, 0.3], "angle": 20}],
    "circles": [{"center": [1.0, -0.5], "radius": 0.2}],
    "segments": [],  # thin line obstacles, none here
    "starts": [  # one slot per robot at least: [x, y] (random heading) or [x, y, heading]
        [-1.6, -1.1],
        [1.6, 1.1, 180],
        [-1.6, 1.1],
        [1.6, -1.1, 180],
    ],
}

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("--quick", action="store_true", help="a tiny run that only checks each step")
parser.add_argument("--out", default="runs/custom_map", help="folder for the PNG, JSON and run")
args = parser.parse_args()
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)

# 1. Build and validate. from_dict checks the format and the geometry; validate(n_robots=...)
#    also checks there are enough start slots for that many robots.
room = Map.from_dict(TWO_ROOMS).validate(n_robots=2)
print(f"map {room.name!r}: {room.width:g} x {room.height:g} m, {len(room.starts)} start slots")

# 2. A broken map is refused with a message that names the element at fault.
broken = {**TWO_ROOMS, "starts": [[0.0, 1.0], *TWO_ROOMS["starts"][1:]]}  # inside the wall
try:
    Map.from_dict(broken)
except MapError as err:
    print(f"refused as expected: {err}")

# 3. Render it: an env on the map, reset, drawn with each robot's goal and lidar rays.
env = MultiRobotNavEnv(num_envs=1, n_robots=2, map=room, seed=0)
env.reset()
png = save_png(render_env(env, lidar=True), out / "two_rooms.png")
print(f"picture: {png}")

# 4. Save it as JSON: a config (and `torchrl-gdq train env.map=...`) takes a file path.
map_file = out / "two_rooms.json"
map_file.write_text(json.dumps(room.to_dict(), indent=2))
assert Map.from_file(map_file) == room

# 5. Train GDQ on it with the Trainer (any config key can be overridden the same way).
overrides = [
    f"env.map={map_file}",
    f"eval.map={map_file}",
    "env.n_robots=2",
    "env.num_envs=8",
    "logging.progress=false",
    f"logging.run_dir={out}",
    "eval.interval_frames=0",
    "eval.gif=false",
]
if args.quick:
    overrides += [
        "total_frames=512",
        "frames_per_batch=128",
        "replay.warmup_frames=128",
        "replay.batch_size=64",
        "eval.steps=50",
        "eval.num_envs=2",
        "model.num_cells=[32]",
        "model.stream_cells=16",
        "env.epoch_timeout=40",  # so that some epochs end within the few steps
    ]
else:
    overrides += ["time_budget_s=60", "total_frames=1000000", "eval.steps=600"]
cfg = load_config(overrides=overrides)
run_dir = out / default_run_name(cfg)  # a new folder each time: the example can be run again
summary = Trainer(cfg, run_dir).train()
print(
    format_table(
        {"training (last 100 epochs)": summary["train"], "greedy eval": summary["eval"]},
        ["success", "collision", "reward", "steps", "epochs"],
    )
)

# 6. Evaluate the saved run greedily, on the new map and on the built-in unseen map.
for name in (str(map_file), "test"):
    steps, num_envs = (50, 2) if args.quick else (600, 8)
    result = evaluate_checkpoint(run_dir, map=name, steps=steps, num_envs=num_envs)
    print(format_table({Path(name).stem: result}, ["success", "collision", "reward", "steps"]))
