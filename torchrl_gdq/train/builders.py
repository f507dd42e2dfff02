"""Build the pieces of a run from its config: env, networks, policy, loss, replay, schedules.

Every algorithm gets the same networks, buffer, n-step, exploration and loop; only
:func:`make_loss` differs between ``gdq``, ``qmix``, ``vdn`` and ``iql``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import (
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import EnvBase
from torchrl.modules.models.multiagent import QMixer, VDNMixer
from torchrl.objectives import HardUpdate, SoftUpdate

from torchrl_gdq.modules import (
    BranchEGreedyModule,
    BranchGreedyModule,
    DuelingQModule,
    GlobalValueMixer,
    MultiAgentDuelingNet,
)
from torchrl_gdq.objectives import BranchingDQNLoss, BranchingMixerDQNLoss, GDQLoss
from torchrl_gdq.train.config import TrainConfig

__all__ = [
    "make_env",
    "make_qnet",
    "make_explorer",
    "make_policy",
    "make_loss",
    "make_replay",
    "make_scheduler",
    "obs_keys",
    "write_gif",
]

GROUP = "agents"
_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def make_env(cfg: TrainConfig, train: bool = True) -> EnvBase:
    """The training env (``cfg.env.map``, seeded by ``cfg.seed``) or the evaluation env
    (``cfg.eval.map``, seeded by ``cfg.eval.seed`` so every algorithm sees the same goals)."""
    e = cfg.env
    num_envs = e.num_envs if train else cfg.eval.num_envs
    seed = cfg.seed if train else cfg.eval.seed
    if e.name == "navigation":
        from torchrl_gdq.envs import MultiRobotNavEnv

        return MultiRobotNavEnv(
            num_envs=num_envs,
            n_robots=e.n_robots,
            map=e.map if train else cfg.eval.map,
            epoch_timeout=e.epoch_timeout,
            horizon=e.horizon,
            history=e.history or None,
            lidar_noise=e.lidar_noise,
            seed=seed,
            device=cfg.device,
        )
    from torchrl_gdq.envs.particle import make_coop_nav_env

    return make_coop_nav_env(
        backend=e.backend,
        num_envs=num_envs,
        n_agents=e.n_robots,
        max_steps=e.max_steps,
        seed=seed,
        device=cfg.device,
    )


def _action_shape(env: EnvBase) -> tuple[int, int]:
    """``(D, K)`` from the env's ``(group, "action")`` spec."""
    spec = env.full_action_spec[GROUP, "action"]
    branches = spec.shape[-1]
    nvec = getattr(spec, "nvec", None)
    if nvec is not None:
        choices = int(torch.as_tensor(nvec).reshape(-1)[0])
    else:
        choices = int(spec.space.n)
    return branches, choices


def obs_keys(cfg: TrainConfig, env: EnvBase) -> list:
    """The keys needed at ``s`` and ``s'`` by the networks and the loss."""
    keys: list = [(GROUP, "observation_history" if cfg.model.core == "lstm" else "observation")]
    if cfg.algo.name == "qmix":
        keys.append("state")
    return keys


def make_qnet(cfg: TrainConfig, env: EnvBase) -> DuelingQModule:
    m = cfg.model
    branches, choices = _action_shape(env)
    obs_dim = env.full_observation_spec[GROUP, "observation"].shape[-1]
    net = MultiAgentDuelingNet(
        obs_dim,
        n_agents=cfg.env.n_robots,
        action_branches=branches,
        action_choices=choices,
        share_params=m.share_params,
        num_cells=m.num_cells,
        activation_class=_ACTIVATIONS[m.activation],
        lstm_hidden_size=64 if m.core == "lstm" else None,
        head_cells=(m.stream_cells,) if m.stream_cells else (),
        device=cfg.device,
    )
    return DuelingQModule(net, group=GROUP)


def make_explorer(cfg: TrainConfig, env: EnvBase) -> BranchEGreedyModule:
    x = cfg.exploration
    _, choices = _action_shape(env)
    return BranchEGreedyModule(
        choices,
        eps_init=x.eps_start,
        eps_end=x.eps_end,
        annealing_num_steps=x.anneal_frames,
        group=GROUP,
        device=cfg.device,
    )


def make_policy(qnet: DuelingQModule, explorer: BranchEGreedyModule | None) -> TensorDictSequential:
    """``qnet -> greedy per branch [-> epsilon-greedy]``."""
    modules = [qnet, BranchGreedyModule(group=GROUP)]
    if explorer is not None:
        modules.append(explorer)
    return TensorDictSequential(*modules)


def make_loss(cfg: TrainConfig, qnet: DuelingQModule, env: EnvBase):
    """The algorithm's loss module and its target-network updater."""
    a = cfg.algo
    common = dict(gamma=a.gamma, loss_function=a.loss_function, agent_target=a.agent_target)
    if a.name == "gdq":
        mixer = TensorDictModule(
            GlobalValueMixer(cfg.env.n_robots, device=cfg.device),
            in_keys=[(GROUP, "state_value")],
            out_keys=["state_value"],
        )
        loss = GDQLoss(
            qnet,
            mixer,
            global_value_weight=a.global_value_weight,
            team_reward=a.team_reward,
            global_termination=a.global_termination,
            next_value_from=None if a.next_value_from == "auto" else a.next_value_from,
            **common,
        )
    elif a.name == "iql":
        loss = BranchingDQNLoss(qnet, **common)
    else:
        if a.name == "vdn":
            mixer_net = VDNMixer(n_agents=cfg.env.n_robots, device=cfg.device)
            in_keys = [(GROUP, "chosen_action_value")]
        else:
            state_shape = env.full_observation_spec["state"].shape[-1:]
            mixer_net = QMixer(
                state_shape=state_shape,
                mixing_embed_dim=a.mixing_embed_dim,
                n_agents=cfg.env.n_robots,
                device=cfg.device,
            )
            in_keys = [(GROUP, "chosen_action_value"), "state"]
        mixer = TensorDictModule(mixer_net, in_keys=in_keys, out_keys=["chosen_action_value"])
        loss = BranchingMixerDQNLoss(qnet, mixer, **common)
    if a.target_update == "soft":
        updater = SoftUpdate(loss, tau=a.tau)
    else:
        updater = HardUpdate(loss, value_network_update_interval=a.hard_update_interval)
    return loss, updater


def make_replay(cfg: TrainConfig, generator: torch.Generator):
    """Prioritized (or uniform) replay of n-step transitions on the CPU (or the run device)."""
    r = cfg.replay
    device = "cpu" if cfg.device == "cpu" else cfg.device
    storage = LazyTensorStorage(r.capacity, device=device)
    if r.prioritized:
        return TensorDictPrioritizedReplayBuffer(
            alpha=r.alpha,
            beta=r.beta_start,
            storage=storage,
            batch_size=r.batch_size,
            priority_key="td_error",
            generator=generator,
        )
    return TensorDictReplayBuffer(
        storage=storage, sampler=RandomSampler(), batch_size=r.batch_size, generator=generator
    )


def make_scheduler(cfg: TrainConfig, optimizer: torch.optim.Optimizer):
    """Learning-rate schedule over the run's expected number of updates."""
    o = cfg.optim
    batches = max(1, cfg.total_frames // cfg.frames_per_batch)
    total = max(1, batches * o.updates_per_batch)
    if o.lr_schedule == "linear":
        return torch.optim.lr_scheduler.LinearLR(
            optimizer, start_factor=1.0, end_factor=o.lr_end_factor, total_iters=total
        )
    if o.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(
            optimizer, T_max=total, eta_min=o.lr * o.lr_end_factor
        )
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _: 1.0)


def write_gif(cfg: TrainConfig, policy: TensorDictSequential, path: Path, steps: int = 300) -> None:
    """An animated GIF of one greedy evaluation rollout (first env), navigation only."""
    if cfg.env.name != "navigation":
        return
    from torchrl_gdq.envs import MultiRobotNavEnv, save_rollout

    env = MultiRobotNavEnv(
        num_envs=1,
        n_robots=cfg.env.n_robots,
        map=cfg.eval.map,
        history=cfg.env.history or None,
        seed=cfg.eval.seed,
        device=cfg.device,
    )
    save_rollout(env, path, steps=steps, policy=policy, every=2)
