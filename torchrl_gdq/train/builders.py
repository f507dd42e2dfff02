"""Build the pieces of a run from its config: env, networks, policy, loss, replay, schedules.

Every algorithm gets the same networks, buffer, n-step, exploration and loop; only
:func:`make_loss` differs between ``gdq``, ``gdq_paper``, ``qmix``, ``vdn`` and ``iql``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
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
from torchrl.objectives import HardUpdate, LossModule, SoftUpdate, ValueEstimators

from torchrl_gdq.modules import (
    BranchEGreedyModule,
    BranchGreedyModule,
    DuelingQModule,
    GlobalValueMixer,
    MultiAgentDuelingNet,
    OthersMeanMixer,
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


def make_env(
    cfg: TrainConfig,
    train: bool = True,
    *,
    map: str | None = None,
    num_envs: int | None = None,
    seed: int | None = None,
) -> EnvBase:
    """The training env (``cfg.env.map``, seeded by ``cfg.seed``) or the evaluation env
    (``cfg.eval.map``, seeded by ``cfg.eval.seed`` so every algorithm sees the same goals).

    The evaluation env pays the paper's reward (progress in a straight line) whatever
    ``env.progress`` trained with, so that evaluated returns compare with the paper's.

    Args:
        cfg: the run's config (``env.name`` picks navigation or coop_nav).
        train: the training env (``env.num_envs`` rooms) or the evaluation env
            (``eval.num_envs`` rooms).
        map, num_envs, seed: override the map (navigation), the number of rooms and the seed.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[32]"])
        >>> env = make_env(cfg)
        >>> env.batch_size, env.map.name
        (torch.Size([2]), 'train')
        >>> make_env(cfg, train=False).map.name
        'test'
        >>> make_env(cfg).progress, make_env(cfg, train=False).progress
        ('geodesic', 'euclidean')
    """
    e = cfg.env
    if num_envs is None:
        num_envs = e.num_envs if train else cfg.eval.num_envs
    if seed is None:
        seed = cfg.seed if train else cfg.eval.seed
    if map is None:
        map = e.map if train else cfg.eval.map
    if e.name == "navigation":
        from torchrl_gdq.envs import MultiRobotNavEnv

        return MultiRobotNavEnv(
            num_envs=num_envs,
            n_robots=e.n_robots,
            map=map,
            epoch_timeout=e.epoch_timeout,
            horizon=e.horizon,
            history=e.history or None,
            lidar_noise=e.lidar_noise,
            lidar_encoding=e.lidar_encoding,
            flat_actions=e.flat_actions,
            progress=e.progress if train else "euclidean",
            reward_sharing=e.reward_sharing,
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
    """The keys needed at ``s`` and ``s'`` by the networks and the loss.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[32]"])
        >>> env = make_env(cfg)
        >>> obs_keys(cfg, env)
        [('agents', 'observation')]
        >>> obs_keys(load_config(overrides=["algo=qmix"]), env)
        [('agents', 'observation'), 'state']
    """
    windowed = cfg.model.core in ("lstm", "stack")
    keys: list = [(GROUP, "observation_history" if windowed else "observation")]
    if cfg.algo.name == "qmix":
        keys.append("state")
    return keys


def make_qnet(cfg: TrainConfig, env: EnvBase) -> DuelingQModule:
    """The robots' :class:`~torchrl_gdq.modules.DuelingQModule` from ``cfg.model`` and the env's specs.

    ``F``, ``D`` and ``K`` come from the env's observation and action specs; the core is an MLP
    of ``model.num_cells`` (with ``model.core=stack``, over the ``env.history`` observations of
    ``("agents", "observation_history")`` side by side; with ``model.core=lstm``, one ReLU layer
    then an LSTM of 64 over that window), each stream one hidden layer of
    ``model.stream_cells``.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[32]"])
        >>> env = make_env(cfg)
        >>> qnet = make_qnet(cfg, env)
        >>> td = qnet(env.reset())
        >>> td["agents", "state_value"].shape, td["agents", "action_value"].shape
        (torch.Size([2, 2, 1]), torch.Size([2, 2, 2, 5]))
    """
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
        frames=cfg.env.history if m.core == "stack" else 1,
        device=cfg.device,
    )
    return DuelingQModule(net, group=GROUP)


def make_explorer(cfg: TrainConfig, env: EnvBase) -> BranchEGreedyModule:
    """Epsilon-greedy per robot and branch, annealed linearly over ``exploration.anneal_frames``.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[32]"])
        >>> env = make_env(cfg)
        >>> explorer = make_explorer(cfg, env)
        >>> float(explorer.eps), explorer.annealing_num_steps
        (1.0, 60000)
    """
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
    """``qnet -> greedy per branch [-> epsilon-greedy]``.

    Args:
        qnet: the robots' Q-network.
        explorer: exploration appended after the greedy choice (``None``: a greedy policy).

    Returns:
        a ``TensorDictSequential`` writing ``("agents", "action")`` int64 ``[*B, N, D]``.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[32]"])
        >>> env = make_env(cfg)
        >>> policy = make_policy(make_qnet(cfg, env), None)
        >>> policy(env.reset())["agents", "action"].shape
        torch.Size([2, 2, 2])
    """
    modules = [qnet, BranchGreedyModule(group=GROUP)]
    if explorer is not None:
        modules.append(explorer)
    return TensorDictSequential(*modules)


def make_loss(cfg: TrainConfig, qnet: DuelingQModule, env: EnvBase):
    """The algorithm's loss module and its target-network updater.

    ``gdq``: :class:`~torchrl_gdq.objectives.GDQLoss` with an
    :class:`~torchrl_gdq.modules.OthersMeanMixer`; ``gdq_paper``: with the paper's
    :class:`~torchrl_gdq.modules.GlobalValueMixer` (two layers of 64, one value per robot or,
    ``algo.gdq.output=joint``, one for the team); ``iql``:
    :class:`~torchrl_gdq.objectives.BranchingDQNLoss`; ``vdn`` / ``qmix``:
    :class:`~torchrl_gdq.objectives.BranchingMixerDQNLoss` over torchrl's ``VDNMixer`` /
    ``QMixer`` (on the env's ``"state"``). ``algo.gamma`` reaches the loss through
    ``make_value_estimator``. The updater is torchrl's ``SoftUpdate`` (``algo.tau``) or
    ``HardUpdate`` (``algo.hard_update_interval``) over every target network of the loss,
    ``None`` when the loss has none (``algo.agent_target=false``).

    Returns:
        ``(loss_module, target_updater)``.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[32]"])
        >>> env = make_env(cfg)
        >>> loss, updater = make_loss(cfg, make_qnet(cfg, env), env)
        >>> type(loss).__name__, type(updater).__name__, type(loss.global_value_network.module).__name__
        ('GDQLoss', 'SoftUpdate', 'OthersMeanMixer')
        >>> paper = load_config(overrides=["algo=gdq_paper", "env.n_robots=2"])
        >>> loss, _ = make_loss(paper, make_qnet(paper, env), env)
        >>> loss.global_value_network.module.per_agent, loss.estimator_fit, round(float(loss.gamma), 4)
        (True, 'state', 0.99)
        >>> qmix_cfg = load_config(overrides=["algo=qmix", "env.n_robots=2"])
        >>> type(make_loss(qmix_cfg, make_qnet(qmix_cfg, env), env)[0]).__name__
        'BranchingMixerDQNLoss'
    """
    # The estimator's and mixer's initial weights are drawn from a forked RNG, so that a seed's
    # robot networks, exploration and replay draw the same numbers whatever the algorithm:
    # paired runs of one seed then differ only by what the algorithm does with them.
    device = torch.device(cfg.device)
    cuda = []  # the CUDA device whose RNG is forked besides the CPU's (none on a CPU run)
    if device.type == "cuda":
        cuda = [torch.cuda.current_device() if device.index is None else device.index]
    with torch.random.fork_rng(devices=cuda):
        loss = _make_loss_module(cfg, qnet, env)
    a = cfg.algo
    if not any(name.startswith("target_") for name, _ in loss.named_children()):
        updater = None
    elif a.target_update == "soft":
        updater = SoftUpdate(loss, tau=a.tau)
    else:
        updater = HardUpdate(loss, value_network_update_interval=a.hard_update_interval)
    return loss, updater


def _make_loss_module(cfg: TrainConfig, qnet: DuelingQModule, env: EnvBase) -> LossModule:
    """The loss module of ``cfg.algo.name`` (see :func:`make_loss`)."""
    a = cfg.algo
    common = dict(loss_function=a.loss_function, delay_value=a.agent_target)
    if a.name in ("gdq", "gdq_paper"):
        n = cfg.env.n_robots
        if a.name == "gdq":
            estimator = OthersMeanMixer(n, device=cfg.device)
        else:
            per_agent = a.gdq.output == "per_agent"
            estimator = GlobalValueMixer(n, per_agent=per_agent, device=cfg.device)
        mixer = TensorDictModule(
            estimator, in_keys=[(GROUP, "state_value")], out_keys=["state_value"]
        )
        loss = GDQLoss(
            qnet,
            mixer,
            estimator_fit=a.gdq.fit,
            global_value_weight=a.gdq.global_value_weight,
            team_reward=a.gdq.team_reward,
            branch_loss=a.branch_loss,
            **common,
        )
        return loss.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)
    if a.name == "iql":
        loss = BranchingDQNLoss(qnet, branch_loss=a.branch_loss, **common)
        return loss.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)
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
    termination = a.mixer_termination
    if termination == "auto":
        termination = "survival" if a.name == "qmix" else "agents"
    loss = BranchingMixerDQNLoss(qnet, mixer, termination=termination, **common)
    return loss.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)


def make_replay(cfg: TrainConfig, generator: torch.Generator):
    """Prioritized (or uniform) replay of n-step transitions on the CPU (or the run device).

    ``TensorDictPrioritizedReplayBuffer`` (``replay.alpha``, ``replay.beta_start``; the
    ``Trainer`` anneals beta to ``replay.beta_end``) with ``priority_key="td_error"``, where
    the losses write their priorities; ``replay.prioritized=false`` gives uniform sampling.

    Args:
        cfg: the run's config.
        generator: the sampler's random generator (part of a checkpoint).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_gdq.train import load_config
        >>> buffer = make_replay(load_config(overrides=["replay.batch_size=4"]), torch.Generator())
        >>> _ = buffer.extend(TensorDict({"x": torch.arange(10.0)}, [10]))
        >>> sample = buffer.sample()
        >>> sample["x"].shape, "priority_weight" in sample.keys()
        (torch.Size([4]), True)
    """
    r = cfg.replay
    storage = LazyTensorStorage(r.capacity, device=cfg.device)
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


def make_scheduler(
    cfg: TrainConfig,
    optimizer: torch.optim.Optimizer,
    progress: Callable[[], float] | None = None,
):
    """Learning-rate schedule over the run's progress.

    ``optim.lr_schedule``: ``constant``, ``linear`` (to ``lr * lr_end_factor``) or ``cosine``.
    ``progress`` returns how far the run is, in ``[0, 1]`` (the :class:`Trainer` passes the
    larger of ``frames / total_frames`` and ``time / time_budget_s``, so that a run ended by its
    time budget still decays); without it, the progress is the update count over
    ``total_frames / frames_per_batch * updates_per_batch`` updates.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["optim.lr_schedule=linear", "total_frames=1280",
        ...                              "frames_per_batch=128", "optim.updates_per_batch=1"])
        >>> opt = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=cfg.optim.lr)
        >>> sched = make_scheduler(cfg, opt)
        >>> for _ in range(10):
        ...     opt.step(); sched.step()
        >>> round(opt.param_groups[0]["lr"] / cfg.optim.lr, 3)
        0.1
    """
    o = cfg.optim
    batches = max(1, cfg.total_frames // cfg.frames_per_batch)
    total = max(1, batches * o.updates_per_batch)
    end = o.lr_end_factor

    def factor(step: int) -> float:
        p = min(1.0, max(0.0, progress() if progress is not None else step / total))
        if o.lr_schedule == "linear":
            return 1.0 - (1.0 - end) * p
        if o.lr_schedule == "cosine":
            return end + (1.0 - end) * 0.5 * (1.0 + math.cos(math.pi * p))
        return 1.0

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def write_gif(cfg: TrainConfig, policy: TensorDictSequential, path: Path, steps: int = 300) -> None:
    """An animated GIF of one greedy evaluation rollout (first env), navigation only.

    The rollout runs on ``cfg.eval.map`` with ``cfg.eval.seed`` (the ``eval.gif`` of a run);
    every second step is a frame. Nothing is written for the particle tasks.

    Examples:
        >>> import tempfile, pathlib
        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[32]"])
        >>> env = make_env(cfg)
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "eval.gif"
        >>> write_gif(cfg, make_policy(make_qnet(cfg, env), None), path, steps=4)
        >>> path.stat().st_size > 0
        True
    """
    if cfg.env.name != "navigation":
        return
    from torchrl_gdq.envs import save_rollout

    env = make_env(cfg, train=False, num_envs=1)
    save_rollout(env, path, steps=steps, policy=policy, every=2)
