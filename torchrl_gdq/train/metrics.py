"""The paper's metrics, from the per-robot epoch records under ``("agents", "info", ...)``.

An epoch is one robot trajectory: it ends on success, collision or timeout. The training
curves are the success rate over each robot's last ``window`` epochs (100 in the paper),
averaged over robots; an evaluation reports success %, mean epoch reward, mean epoch length
(steps) and collision %, over all epochs that ended during it.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = [
    "EpochTracker",
    "epoch_records",
    "summarize_epochs",
    "NavigationMetrics",
    "CoopNavTrainingMetrics",
    "make_task_metrics",
]

_OUTCOMES = ("success", "collision", "timeout")


def epoch_records(data: TensorDictBase, group: str = "agents") -> dict[str, torch.Tensor]:
    """Flatten the epochs that ended in ``data`` (any batch shape ``[*B, N]``).

    Args:
        data: env output, a rollout or a collector batch holding ``(group, "info", ...)`` (under
            ``"next"`` or at the root), each ``[*B, N, 1]``.
        group: the agent group's name.

    Returns:
        dict of 1-D tensors of equal length (one entry per ended epoch): ``robot`` (index),
        ``success``, ``collision``, ``timeout`` (bool), ``epoch_return``, ``epoch_length``.

    Examples:
        >>> from tensordict import TensorDict
        >>> info = {k: torch.zeros(2, 3, 1, dtype=torch.bool) for k in ("success", "collision", "timeout")}
        >>> info["success"][1, 2] = True
        >>> info["epoch_return"] = torch.zeros(2, 3, 1); info["epoch_return"][1, 2] = 29.0
        >>> info["epoch_length"] = torch.zeros(2, 3, 1); info["epoch_length"][1, 2] = 240.0
        >>> rec = epoch_records(TensorDict({("next", "agents", "info"): info}, [2]))
        >>> rec["robot"], rec["success"], rec["epoch_return"]
        (tensor([2]), tensor([True]), tensor([29.]))
    """
    info = data.get(("next", group, "info"), None)
    if info is None:
        info = data.get((group, "info"))
    flags = {k: info[k].squeeze(-1) for k in _OUTCOMES}  # [*B, N]
    ended = flags["success"] | flags["collision"] | flags["timeout"]
    n = ended.shape[-1]
    robot = torch.arange(n, device=ended.device).expand_as(ended)
    # order: time-major within each env, so a robot's epochs stay in time order per env
    out = {"robot": robot[ended]}
    for k in _OUTCOMES:
        out[k] = flags[k][ended]
    for k in ("epoch_return", "epoch_length"):
        out[k] = info[k].squeeze(-1)[ended].float()
    return out


def summarize_epochs(records: dict[str, torch.Tensor]) -> dict[str, float]:
    """Success %, collision %, timeout %, mean reward and steps over the given epochs.

    Args:
        records: the output of :func:`epoch_records`.

    Returns:
        ``epochs``, ``success``, ``collision``, ``timeout`` (% of epochs), ``reward`` (mean
        epoch return) and ``steps`` (mean epoch length); ``nan`` when there is no epoch.

    Examples:
        >>> rec = {"success": torch.tensor([True, False]), "collision": torch.tensor([False, True]),
        ...        "timeout": torch.tensor([False, False]), "epoch_return": torch.tensor([29.0, -1.0]),
        ...        "epoch_length": torch.tensor([200.0, 50.0])}
        >>> summarize_epochs(rec)
        {'epochs': 2, 'success': 50.0, 'collision': 50.0, 'timeout': 0.0, 'reward': 14.0, 'steps': 125.0}
    """
    count = int(records["success"].numel())
    if count == 0:
        nan = float("nan")
        return {"epochs": 0, "success": nan, "collision": nan, "timeout": nan, "reward": nan,
                "steps": nan}  # fmt: skip
    return {
        "epochs": count,
        "success": 100.0 * records["success"].float().mean().item(),
        "collision": 100.0 * records["collision"].float().mean().item(),
        "timeout": 100.0 * records["timeout"].float().mean().item(),
        "reward": records["epoch_return"].mean().item(),
        "steps": records["epoch_length"].mean().item(),
    }


class EpochTracker:
    """Rolling window of each robot's last ``window`` epochs during training.

    Example:
        >>> tracker = EpochTracker(n_robots=2, window=3)
        >>> tracker.add({"robot": torch.tensor([0, 0, 1]), "success": torch.tensor([1, 0, 1]).bool(),
        ...              "collision": torch.tensor([0, 1, 0]).bool(),
        ...              "timeout": torch.zeros(3, dtype=torch.bool),
        ...              "epoch_return": torch.tensor([29.0, -1.0, 28.0]),
        ...              "epoch_length": torch.tensor([200.0, 50.0, 180.0])})
        >>> round(tracker.summary()["success"], 1)  # robot 0: 50 %, robot 1: 100 %
        75.0
    """

    def __init__(self, n_robots: int, window: int = 100) -> None:
        self.n_robots, self.window = n_robots, window
        self.total_epochs = 0
        self._hist: dict[str, list[torch.Tensor]] = {
            k: [torch.zeros(0) for _ in range(n_robots)] for k in self._FIELDS
        }

    _FIELDS = {"success": "success", "collision": "collision", "reward": "epoch_return",
               "steps": "epoch_length"}  # fmt: skip

    def add(self, records: dict[str, torch.Tensor]) -> None:
        """Append the epochs of :func:`epoch_records` to each robot's window."""
        robot = records["robot"].cpu()
        self.total_epochs += int(robot.numel())
        for k, hist in self._hist.items():
            values = records[self._FIELDS[k]].float().cpu()
            for i in range(self.n_robots):
                hist[i] = torch.cat([hist[i], values[robot == i]])[-self.window :]

    def summary(self) -> dict[str, float]:
        """Means over each robot's window, then over robots (robots with no epoch are skipped)."""
        out: dict[str, float] = {"epochs": float(self.total_epochs)}
        for k, hist in self._hist.items():
            per_robot = [h.mean().item() for h in hist if h.numel()]
            value = sum(per_robot) / len(per_robot) if per_robot else float("nan")
            out[k] = 100.0 * value if k in ("success", "collision") else value
        return out

    def state_dict(self) -> dict:
        """The windows and the epoch count (tensors and ints: checkpoint-safe)."""
        return {"total_epochs": self.total_epochs, "hist": self._hist}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.total_epochs = int(state["total_epochs"])
        self._hist = {k: [t.clone() for t in v] for k, v in state["hist"].items()}


class NavigationMetrics:
    """Training and evaluation metrics of the navigation task (per-robot epochs).

    Training: an :class:`EpochTracker` over each robot's last ``window`` epochs (``headline``:
    the success rate the progress bar shows). Evaluation: :func:`summarize_epochs` over every
    epoch that ended in a rollout.

    Args:
        n_robots: robots ``N``.
        window: epochs per robot in the training window (100, as the paper).

    Examples:
        >>> from torchrl_gdq.envs import MultiRobotNavEnv
        >>> env = MultiRobotNavEnv(num_envs=2, n_robots=2, epoch_timeout=10, seed=0)
        >>> rollout = env.rollout(30, break_when_any_done=False)  # random actions, [2, 30]
        >>> metrics = NavigationMetrics(n_robots=2)
        >>> metrics.add(rollout)
        >>> metrics.summary()["epochs"] == metrics.evaluate(rollout)["epochs"] > 0
        True
    """

    headline = "success"

    def __init__(self, n_robots: int, window: int = 100) -> None:
        self.tracker = EpochTracker(n_robots, window)

    def add(self, batch: TensorDictBase) -> None:
        """Add the epochs that ended in a collector batch ``[B, T]``."""
        self.tracker.add(epoch_records(batch))

    def summary(self) -> dict[str, float]:
        """Training metrics over each robot's window (see :meth:`EpochTracker.summary`)."""
        return self.tracker.summary()

    @staticmethod
    def evaluate(rollout: TensorDictBase) -> dict[str, float]:
        """:func:`summarize_epochs` of every epoch that ended in ``rollout``."""
        return summarize_epochs(epoch_records(rollout))

    def state_dict(self) -> dict:
        """Checkpoint-safe state (see :meth:`EpochTracker.state_dict`)."""
        return self.tracker.state_dict()

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.tracker.load_state_dict(state)


class CoopNavTrainingMetrics:
    """The paper's Fig. 3 metrics (reward, landmark distance, collision %) over the last
    ``window`` finished episodes of cooperative navigation.

    Args:
        window: finished episodes averaged by :meth:`summary`.

    Examples:
        >>> from torchrl_gdq.envs.particle import make_coop_nav_env
        >>> env = make_coop_nav_env("vmas", num_envs=4, max_steps=5, seed=0)
        >>> metrics = CoopNavTrainingMetrics()
        >>> metrics.add(env.rollout(10, break_when_any_done=False))  # 2 episodes per env
        >>> metrics.summary()["episodes"]
        8.0
    """

    headline = "episode_reward"

    def __init__(self, window: int = 100) -> None:
        from torchrl_gdq.envs.particle import CoopNavMetrics

        self._metrics = CoopNavMetrics()
        self.window = window

    def add(self, batch: TensorDictBase) -> None:
        """Add a collector batch or rollout ``[B, T]`` (episodes continue across calls)."""
        self._metrics.update(batch)

    def summary(self) -> dict[str, float]:
        """Means over the last ``window`` finished episodes, and ``episodes`` (all finished)."""
        per = self._metrics.per_episode()
        n = per["episode_reward"].numel()
        out = {k: (v[-self.window :].mean().item() if n else float("nan")) for k, v in per.items()}
        out["episodes"] = float(n)
        return out

    @staticmethod
    def evaluate(rollout: TensorDictBase) -> dict[str, float]:
        """:meth:`CoopNavMetrics.compute` over the episodes that finished in ``rollout``."""
        from torchrl_gdq.envs.particle import CoopNavMetrics

        return CoopNavMetrics().update(rollout).compute()

    def state_dict(self) -> dict:
        """Running and finished episodes (checkpoint-safe)."""
        return {"running": self._metrics._running, "episodes": self._metrics._episodes}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        self._metrics._running = state["running"]
        self._metrics._episodes = {k: list(v) for k, v in state["episodes"].items()}


def make_task_metrics(env_name: str, n_robots: int):
    """The metrics object of a task: ``add(batch)``, ``summary()``, ``evaluate(rollout)``.

    Args:
        env_name: ``"navigation"`` or ``"coop_nav"`` (the config's ``env.name``).
        n_robots: robots ``N``.

    Examples:
        >>> type(make_task_metrics("navigation", 4)).__name__
        'NavigationMetrics'
        >>> make_task_metrics("coop_nav", 3).headline
        'episode_reward'
    """
    if env_name == "navigation":
        return NavigationMetrics(n_robots)
    return CoopNavTrainingMetrics()
