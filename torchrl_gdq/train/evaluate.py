"""Greedy evaluation: run a policy without exploration and report the paper's metrics."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from torchrl_gdq.train.config import TrainConfig
from torchrl_gdq.train.metrics import CoopNavTrainingMetrics, NavigationMetrics

__all__ = ["evaluate", "evaluate_checkpoint", "load_policy", "reward_note"]


@torch.no_grad()
def evaluate(
    env: EnvBase, policy: TensorDictModuleBase, steps: int, task: str = "navigation"
) -> dict[str, float]:
    """Roll ``policy`` for ``steps`` env steps (all envs at once) from a fresh reset.

    Crashed robots are respawned as in training (``step_and_maybe_reset``). Epochs still running
    at the end are not counted. Pass a greedy policy (``make_policy(qnet, None)``): an
    exploration module in it would still explore.

    Args:
        env: a batched env with the ``docs/keys.md`` layout (``MultiRobotNavEnv`` or
            ``make_coop_nav_env(...)``).
        policy: reads the observation, writes ``("agents", "action")``.
        steps: env steps per env.
        task: ``"navigation"`` or ``"coop_nav"``: which metrics to compute.

    Returns:
        navigation: ``epochs``, ``success`` %, ``collision`` %, ``timeout`` %, mean epoch
        ``reward``, mean epoch length ``steps`` (``nan`` when no epoch ended); coop_nav: the
        Fig. 3 metrics of :class:`~torchrl_gdq.envs.particle.CoopNavMetrics`.

    Examples:
        >>> from torchrl_gdq.envs import MultiRobotNavEnv
        >>> from torchrl_gdq.train import builders, load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "model.num_cells=[32]"])
        >>> env = MultiRobotNavEnv(num_envs=2, n_robots=2, map="test", epoch_timeout=20, seed=0)
        >>> policy = builders.make_policy(builders.make_qnet(cfg, env), None)  # untrained, greedy
        >>> result = evaluate(env, policy, steps=50)
        >>> sorted(result)
        ['collision', 'epochs', 'reward', 'steps', 'success', 'timeout']
        >>> result["epochs"] > 0, round(result["success"] + result["collision"] + result["timeout"], 3)
        (True, 100.0)
    """
    rollout = env.rollout(steps, policy, break_when_any_done=False)
    if task == "navigation":
        return NavigationMetrics.evaluate(rollout)
    return CoopNavTrainingMetrics.evaluate(rollout)


def load_policy(checkpoint: str | Path, device: str | None = None):
    """The greedy policy saved in ``checkpoint`` (a checkpoint folder or a run folder).

    Args:
        checkpoint: a ``ckpt-*`` folder, or a run folder (its ``latest`` checkpoint).
        device: where to load it (``None``: the run's ``device``).

    Returns:
        ``(cfg, policy)``: the run's config and ``qnet -> greedy per branch``, a
        ``TensorDictSequential`` reading ``("agents", "observation")`` ``[*B, N, F]`` and writing
        ``("agents", "action")`` int64 ``[*B, N, D]``.

    Examples:
        A checkpoint only needs the config and the loss module's weights (a ``Trainer`` writes
        them with everything else needed to resume):

        >>> import tempfile
        >>> from tensordict import TensorDict
        >>> from torchrl_gdq.train import builders, load_config
        >>> from torchrl_gdq.train.checkpoint import save_checkpoint
        >>> from torchrl_gdq.train.config import config_to_dict
        >>> cfg = load_config(overrides=["env.n_robots=2", "eval.num_envs=1", "model.num_cells=[32]"])
        >>> env = builders.make_env(cfg, train=False)
        >>> loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
        >>> run = tempfile.mkdtemp()
        >>> state = {"format": 1, "config": config_to_dict(cfg), "loss_module": loss.state_dict()}
        >>> _ = save_checkpoint(run, "ckpt-0000000000", state)
        >>> cfg2, policy = load_policy(run)
        >>> obs = TensorDict({("agents", "observation"): torch.zeros(3, 2, 35)}, [3])
        >>> policy(obs)["agents", "action"].shape
        torch.Size([3, 2, 2])
        >>> evaluate_checkpoint(run, map="test", steps=20, num_envs=1)["epochs"] >= 0
        True
    """
    from torchrl_gdq.train import builders

    cfg, qnet, _ = load_trained(checkpoint, device)
    return cfg, builders.make_policy(qnet, None)


def load_trained(checkpoint: str | Path, device: str | None = None):
    """The config, robots' Q-network and loss module (online and target weights) of a checkpoint.

    Returns:
        ``(cfg, qnet, loss_module)``; ``qnet`` holds the loss module's online robot weights.
    """
    from torchrl_gdq.train import builders
    from torchrl_gdq.train.checkpoint import load_checkpoint
    from torchrl_gdq.train.config import config_from_dict

    state, _ = load_checkpoint(checkpoint, require=("config", "loss_module"))  # named errors
    cfg = config_from_dict(state["config"], [f"device={device}"] if device else [])
    env = builders.make_env(cfg, train=False)
    qnet = builders.make_qnet(cfg, env)
    loss, _ = builders.make_loss(cfg, qnet, env)
    loss.load_state_dict(state["loss_module"])
    env.close(raise_if_closed=False)  # a pettingzoo SerialEnv that never started
    return cfg, qnet, loss


def evaluate_checkpoint(
    checkpoint: str | Path,
    map: str = "test",
    steps: int = 1000,
    num_envs: int = 8,
    seed: int = 12345,
    device: str | None = None,
    **perturbations,
) -> dict[str, float]:
    """Greedy evaluation of a saved run on ``map`` (the unseen ``test`` map by default).

    What ``torchrl-gdq eval RUN --map test`` runs; the env is the run's own (robots, epoch
    timeout, history) on ``map``, seeded with ``seed`` so every run sees the same goals.

    Args:
        checkpoint: a ``ckpt-*`` folder, or a run folder (its ``latest`` checkpoint).
        map: a built-in map name or a ``.json`` / ``.yaml`` map file.
        steps: env steps per env.
        num_envs: rooms evaluated side by side.
        seed: the evaluation env's seed.
        device: where to run (``None``: the run's ``device``).
        **perturbations: sim-to-real perturbations of the navigation env, the keywords of
            :func:`torchrl_gdq.envs.perturb.perturb` (``lidar_noise``, ``ray_dropout``,
            ``ray_dropout_value``, ``control_delay``, ``velocity_noise``), seeded by ``seed``.

    Returns:
        the metrics of :func:`evaluate` (:func:`reward_note` says where the evaluation env pays
        another reward than the run trained with).

    Examples:
        See :func:`load_policy` for a checkpoint made by hand; on a trained run::

            evaluate_checkpoint("runs/gdq-n4-120000", map="test", steps=2000)
            evaluate_checkpoint("runs/gdq-n4-120000", ray_dropout=0.1, control_delay=1)
    """
    from torchrl_gdq.envs.perturb import perturb
    from torchrl_gdq.train import builders

    cfg, policy = load_policy(checkpoint, device)
    env = builders.make_env(cfg, train=False, map=map, num_envs=num_envs, seed=seed)
    if any(perturbations.values()):
        env = perturb(env, seed=seed, **perturbations)
    try:
        return evaluate(env, policy, steps, cfg.env.name)
    finally:
        env.close()


def reward_note(cfg: TrainConfig) -> str | None:
    """What differs between the reward the evaluation env (``make_env(cfg, train=False)``)
    pays and the one the run of ``cfg`` trained with (``None`` where they are the same).

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> print(reward_note(load_config(overrides=["env.n_robots=2"])))
        reward: evaluated with euclidean progress (the paper's), trained with geodesic progress
        >>> reward_note(load_config(overrides=["env.progress=euclidean"])) is None
        True
    """
    from torchrl_gdq.train import builders

    if cfg.env.name != "navigation":
        return None
    progress = builders.make_env(cfg, train=False, num_envs=1).progress
    if progress == cfg.env.progress:
        return None
    paper = " (the paper's)" if progress == "euclidean" else ""
    return f"reward: evaluated with {progress} progress{paper}, trained with {cfg.env.progress} progress"
