"""Cooperative navigation (particle ``simple_spread``): train one algorithm on VMAS, then evaluate.

The paper's task of section III-C with its networks (3 agents, 2x64 hidden units, Adam 1e-3),
through ``env=coop_nav`` (``ENV_PRESETS["coop_nav"]``: gamma 0.95, L2 TD loss, 32 batched VMAS
worlds) and relu instead of the paper's tanh (tanh did not learn here: see
docs/tutorials/coop-nav.md). Prints the greedy reward, distance from the landmarks and
collision % of a random policy and of the agents before and after training, on the same
evaluation episodes. Any config key can be overridden on the command line::

    python examples/coop_nav.py                         # GDQ, 100k env steps, ~1.5 minutes
    python examples/coop_nav.py --algo qmix total_frames=150000
    python examples/coop_nav.py env.backend=pettingzoo env.num_envs=8 frames_per_batch=64
    python examples/coop_nav.py --quick                 # a few seconds: does it run?

100k env steps reach the bend of the learning curve; the published protocol
(``benchmarks/protocols/coop_nav_vmas.yaml``) trains 300k, where every algorithm's curve is flat.

Outputs go to ``runs/<name>/``: config.yaml, metrics.csv (``train/episode_reward``, ...),
eval.csv, learning_curve.png and checkpoints (``torchrl-gdq resume runs/<name>`` continues).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("WANDB_MODE", "offline")

from torchrl_gdq.cli import format_table  # noqa: E402
from torchrl_gdq.train import Trainer, builders, evaluate, load_config  # noqa: E402
from torchrl_gdq.train.run_folder import default_run_name  # noqa: E402

DEFAULTS = ["env=coop_nav", "model.activation=relu", "total_frames=100000",
            "exploration.anneal_frames=40000", "eval.interval_frames=0"]  # fmt: skip
QUICK = ["total_frames=768", "env.num_envs=4", "frames_per_batch=128", "replay.warmup_frames=256",
         "replay.batch_size=64", "optim.updates_per_batch=2", "exploration.anneal_frames=512",
         "logging.interval_frames=256", "checkpoint.interval_frames=0", "eval.steps=50",
         "eval.num_envs=4"]  # fmt: skip
# the metrics of the paper's Fig. 3 and the digits shown
COLUMNS = {"episode_reward": 1, "landmark_distance": 3, "collision_percentage": 2, "episodes": 0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--algo", default="gdq_paper", choices=["gdq_paper", "gdq", "qmix", "vdn", "iql"]
    )
    parser.add_argument("--quick", action="store_true", help="a few seconds: does it run?")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = parser.parse_args()
    overrides = [*DEFAULTS, f"algo={args.algo}", *(QUICK if args.quick else []), *args.overrides]
    cfg = load_config(overrides=overrides)
    run_dir = Path(cfg.logging.run_dir) / default_run_name(cfg)
    print(
        f"Training {cfg.algo.name.upper()} on {cfg.env.backend} simple_spread ({cfg.env.n_robots} "
        f"agents, {cfg.env.num_envs} envs) for {cfg.total_frames} env steps; outputs in {run_dir}"
    )
    trainer = Trainer(cfg, run_dir)

    def greedy() -> dict[str, float]:
        """The Fig. 3 metrics of the greedy agents on the evaluation episodes (``eval.seed``)."""
        env = builders.make_env(cfg, train=False)
        try:
            return evaluate(env, trainer.greedy_policy, cfg.eval.steps, task="coop_nav")
        finally:
            env.close()

    env = builders.make_env(cfg, train=False)  # no policy: uniformly random actions
    rows = {"random policy": evaluate(env, None, cfg.eval.steps, task="coop_nav")}
    env.close()
    rows["greedy, before training"] = greedy()
    trainer.train()
    rows["greedy, after training"] = greedy()
    print(
        f"\nGreedy evaluation ({cfg.eval.num_envs} envs x {cfg.eval.steps} steps, "
        f"{trainer.frames} training frames, {trainer.train_time:.0f} s of training):"
    )
    shown = {name: {k: f"{v[k]:.{d}f}" for k, d in COLUMNS.items()} for name, v in rows.items()}
    print(format_table(shown, list(COLUMNS)))
    print(f"\nLearning curve: {run_dir / 'learning_curve.png'}")


if __name__ == "__main__":
    main()
