"""Learning checks: GDQ's two presets learn to reach goals on the `train` map.

``algo=gdq`` (the navigation default) and ``algo=gdq_paper`` (the paper's estimator). CI runs
the short form (2 robots, 24k env steps, about a minute each on 2 cores); ``RUN_SLOW=1`` runs
the long form (120k env steps) with a stricter bar. CPU training with a fixed seed is
deterministic, so the bars sit well below what the run reaches, to absorb differences between
machines' float kernels, not luck.
"""

import math
import os

import pytest

from torchrl_gdq.train import Trainer, builders, evaluate, load_config

SLOW = bool(os.environ.get("RUN_SLOW"))
FRAMES, ANNEAL, BAR = (120_000, 60_000, 40.0) if SLOW else (24_000, 12_000, 15.0)


def _greedy_success(cfg, qnet) -> dict[str, float]:
    env = builders.make_env(cfg, train=False, map="train", num_envs=4, seed=12345)
    try:
        return evaluate(env, builders.make_policy(qnet, None), steps=600)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gdq", "gdq_paper"])
def test_gdq_learns_to_reach_goals(algo, tmp_path):
    cfg = load_config(
        overrides=[
            f"algo={algo}",
            "env.n_robots=2",
            f"total_frames={FRAMES}",
            f"exploration.anneal_frames={ANNEAL}",
            "logging.progress=false",
            "eval.interval_frames=0",
            "eval.steps=50",
            "eval.gif=false",
            "checkpoint.interval_frames=0",
        ]
    )
    trainer = Trainer(cfg, tmp_path)
    before = _greedy_success(cfg, trainer.qnet)
    trainer.train()
    after = _greedy_success(cfg, trainer.qnet)
    assert after["success"] >= BAR, (before, after)
    assert after["success"] >= before["success"] + BAR / 2
    assert after["collision"] < before["collision"]
    # no collapse under way: the diagnostics stay finite and on the scale of a robot's return
    last = trainer.history[-1]
    assert all(math.isfinite(v) for k, v in last.items() if k.startswith("loss/"))
    assert -5.0 < last["loss/agent_value_mean"] < 40.0
    assert -5.0 < last["loss/global_value_mean"] < 40.0
