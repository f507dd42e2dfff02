"""Greedy evaluation: run a policy without exploration and report the paper's metrics."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from torchrl_gdq.train.metrics import CoopNavTrainingMetrics, NavigationMetrics

__all__ = ["evaluate", "evaluate_checkpoint", "load_policy"]


@torch.no_grad()
def evaluate(
    env: EnvBase, policy: TensorDictModuleBase, steps: int, task: str = "navigation"
) -> dict[str, float]:
    """Roll ``policy`` for ``steps`` env steps (all envs at once) from a fresh reset.

    Crashed robots are respawned as in training (``step_and_maybe_reset``). Epochs still running
    at the end are not counted.

    Returns:
        navigation: ``epochs``, ``success`` %, ``collision`` %, ``timeout`` %, mean epoch
        ``reward``, mean epoch length ``steps``; coop_nav: the Fig. 3 metrics.
    """
    rollout = env.rollout(steps, policy, break_when_any_done=False)
    if task == "navigation":
        return NavigationMetrics.evaluate(rollout)
    return CoopNavTrainingMetrics.evaluate(rollout)


def load_policy(checkpoint: str | Path, device: str | None = None):
    """The greedy policy saved in ``checkpoint`` (a checkpoint folder or a run folder).

    Returns:
        ``(cfg, policy)``: the run's config and ``qnet -> greedy per branch``.
    """
    from torchrl_gdq.train import builders
    from torchrl_gdq.train.checkpoint import load_checkpoint
    from torchrl_gdq.train.config import config_from_dict

    state, _ = load_checkpoint(checkpoint)
    cfg = config_from_dict(state["config"], [f"device={device}"] if device else [])
    env = builders.make_env(cfg, train=False)
    qnet = builders.make_qnet(cfg, env)
    loss, _ = builders.make_loss(cfg, qnet, env)
    loss.load_state_dict(state["loss_module"])
    env.close()
    return cfg, builders.make_policy(qnet, None)


def evaluate_checkpoint(
    checkpoint: str | Path,
    map: str = "test",
    steps: int = 1000,
    num_envs: int = 8,
    seed: int = 12345,
    device: str | None = None,
) -> dict[str, float]:
    """Greedy evaluation of a saved run on ``map`` (the unseen ``test`` map by default)."""
    from torchrl_gdq.train import builders
    from torchrl_gdq.train.config import config_from_dict, config_to_dict

    cfg, policy = load_policy(checkpoint, device)
    d = config_to_dict(cfg)
    d["eval"].update(map=map, num_envs=num_envs, seed=seed, steps=steps)
    env = builders.make_env(config_from_dict(d), train=False)
    try:
        return evaluate(env, policy, steps, cfg.env.name)
    finally:
        env.close()
