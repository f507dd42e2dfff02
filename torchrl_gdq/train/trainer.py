"""The training loop: Collector -> n-step -> prioritized replay -> loss -> Adam -> targets.

The loop only wires the pieces together through TensorDict keys (``docs/keys.md``); which
algorithm runs is decided by :func:`~torchrl_gdq.train.builders.make_loss` alone.
"""

from __future__ import annotations

import contextlib
import functools
import math
import random
import signal
import threading
import time
import weakref
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from torchrl_gdq.train import builders
from torchrl_gdq.train.checkpoint import load_checkpoint, prune_checkpoints, save_checkpoint
from torchrl_gdq.train.config import (
    TrainConfig,
    check_runnable,
    check_same_config,
    config_from_dict,
    config_to_dict,
    save_config,
)
from torchrl_gdq.train.evaluate import evaluate
from torchrl_gdq.train.logs import RunLogger
from torchrl_gdq.train.metrics import make_task_metrics
from torchrl_gdq.train.nstep import NStepBuilder
from torchrl_gdq.train.replay_state import read_replay, restore_replay, save_replay
from torchrl_gdq.train.run_folder import RunFolder

__all__ = ["Trainer", "NonFiniteLossError", "TrainingInterrupted"]

CHECKPOINT_FORMAT = 1
# what Trainer.resume reads from a checkpoint's state.pt
STATE_KEYS = ("config", "loss_module", "optimizer", "scheduler", "explorer", "env", "carrier",
              "nstep", "metrics", "counters", "history", "eval_history", "rng")  # fmt: skip


def _training_env(cfg: TrainConfig):
    """The training env with the domain randomisation of ``cfg.env`` (``envs.perturb``)."""
    env = builders.make_env(cfg, train=True)
    if cfg.env.name != "navigation":
        return env
    from torchrl_gdq.envs.perturb import perturb

    e = cfg.env
    return perturb(
        env,
        ray_dropout=e.ray_dropout,
        ray_dropout_value=e.ray_dropout_value,
        control_delay=e.control_delay,
        velocity_noise=e.velocity_noise,
        seed=cfg.seed + 2,
    )


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or inf; a checkpoint from before that update was written.

    The message names the update, the frame, the checkpoint folder
    (``ckpt-before-nonfinite``) and every loss output, so a diverging run can be inspected.

    Examples:
        >>> issubclass(NonFiniteLossError, FloatingPointError)
        True
    """


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped on SIGINT or SIGTERM; a checkpoint of the state at the stop was written.

    :meth:`Trainer.train` installs the stop: the first SIGINT (Ctrl-C) or SIGTERM (``kill``, a
    batch scheduler's preemption) ends training after the batch under way, writes a
    checkpoint and raises this; ``Trainer.resume`` (``torchrl-gdq resume RUN``) continues from
    it. A second Ctrl-C stops at once (the previous checkpoint stays); a second SIGTERM is
    ignored while the checkpoint is written.

    Attributes:
        signum: the signal (``signal.SIGINT`` or ``signal.SIGTERM``).
        frames: env frames trained when training stopped.
        checkpoint: the checkpoint folder written.

    Examples:
        >>> import signal
        >>> err = TrainingInterrupted(signal.SIGTERM, 4096, "runs/r/ckpt-0000004096")
        >>> print(err)
        stopped by SIGTERM at frame 4096: checkpoint runs/r/ckpt-0000004096 written; `torchrl-gdq resume runs/r` continues the run
    """

    def __init__(self, signum: int, frames: int, checkpoint: str | Path) -> None:
        self.signum, self.frames, self.checkpoint = int(signum), int(frames), Path(checkpoint)
        super().__init__(
            f"stopped by {signal.Signals(self.signum).name} at frame {self.frames}: checkpoint "
            f"{self.checkpoint} written; `torchrl-gdq resume {self.checkpoint.parent}` "
            "continues the run"
        )

    def __reduce__(self):  # it crosses process boundaries (sweep workers)
        return type(self), (self.signum, self.frames, self.checkpoint)


class _StopRequests:
    """While entered (main thread only): SIGINT and SIGTERM ask training to stop.

    ``signum`` is the first signal received, ``None`` before one. A second SIGINT raises
    ``KeyboardInterrupt`` at once; a second SIGTERM is ignored. The previous handlers come
    back on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopRequests:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
        elif signum == signal.SIGINT:
            raise KeyboardInterrupt

    def __exit__(self, *exc: Any) -> None:
        for s, handler in self._previous.items():  # None: installed outside Python
            signal.signal(s, signal.SIG_DFL if handler is None else handler)


class Trainer:
    """One training run of ``cfg`` in ``run_dir``.

    Builds everything from the config (:mod:`torchrl_gdq.train.builders`): the env, the robots'
    Q-network, exploration, the loss and its target updater, Adam, the replay buffer, the
    n-step builder, a torchrl ``Collector``, the task metrics and the run logger; writes
    ``config.yaml``. :meth:`train` runs until ``total_frames`` or ``time_budget_s``, then
    evaluates greedily on ``eval.map`` and writes a checkpoint; :meth:`resume` continues a run
    bit for bit. SIGINT or SIGTERM during training ends it with a checkpoint
    (:class:`TrainingInterrupted`).

    Everything checkable is checked before anything is built or written
    (:func:`~torchrl_gdq.train.config.check_runnable`: device, maps); the run folder is then
    claimed exclusively (``torchrl_gdq.train.run_folder.RunFolder``) until :meth:`train`
    ends or :meth:`close` is called.

    Args:
        cfg: the validated config.
        run_dir: the run folder (created if needed; a folder that holds a run is refused).
        resume: continue the run in ``run_dir`` (use :meth:`resume`, which also restores it).

    Examples:
        A run of a few seconds (the tutorials run longer ones; ``torchrl-gdq train`` is this):

        >>> from torchrl_gdq.train import load_config
        >>> cfg = load_config(overrides=["total_frames=256", "env.num_envs=2", "env.n_robots=2",
        ...     "frames_per_batch=64", "replay.warmup_frames=64", "replay.batch_size=32",
        ...     "logging.progress=false", "eval.steps=20", "eval.num_envs=1", "eval.gif=false"])
        >>> import tempfile; run = Trainer(cfg, tempfile.mkdtemp()).train()  # doctest: +SKIP
        >>> sorted(run)  # doctest: +SKIP
        ['eval', 'frames', 'train']
    """

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, *, resume: bool = False) -> None:
        check_runnable(cfg)
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.folder = RunFolder.claim(self.run_dir, new=not resume)
        self._release = weakref.finalize(self, self.folder.release)
        try:
            self._build(cfg)
        except BaseException:
            self.close()
            if not resume:  # leave no empty folder behind
                with contextlib.suppress(OSError):
                    self.run_dir.rmdir()
            raise

    def _build(self, cfg: TrainConfig) -> None:
        torch.set_num_threads(cfg.threads)
        _seed_everything(cfg.seed)
        self.device = torch.device(cfg.device)

        self.env = _training_env(cfg)
        self.qnet = builders.make_qnet(cfg, self.env)
        self.explorer = builders.make_explorer(cfg, self.env)
        self.policy = builders.make_policy(self.qnet, self.explorer)
        self.greedy_policy = builders.make_policy(self.qnet, None)
        self.loss_module, self.target_updater = builders.make_loss(cfg, self.qnet, self.env)
        self.optimizer = torch.optim.Adam(
            self.loss_module.parameters(), lr=cfg.optim.lr, fused=True
        )
        self.frames = 0
        self.updates = 0
        self.train_time = 0.0
        self.scheduler = builders.make_scheduler(cfg, self.optimizer, self._progress)
        self.buffer_rng = torch.Generator().manual_seed(cfg.seed + 1)
        self.buffer = builders.make_replay(cfg, self.buffer_rng)
        self.nstep = NStepBuilder(
            cfg.algo.n_step,
            cfg.algo.gamma,
            obs_keys=builders.obs_keys(cfg, self.env),
            action_key=("agents", "action"),
        )
        self.asynchronous = cfg.collector_processes > 0
        self.collector = Collector(
            functools.partial(_training_env, cfg) if self.asynchronous else self.env,
            self.policy,
            frames_per_batch=cfg.frames_per_batch,
            total_frames=-1,
            auto_register_policy_transforms=False,
            **(_async_collector_kwargs() if self.asynchronous else {}),
        )
        self.metrics = make_task_metrics(cfg.env.name, cfg.env.n_robots)
        self.last_log = self.last_eval = self.last_ckpt = 0
        self.update_stats: list[dict[str, torch.Tensor]] = []  # the updates since the last log row
        self.history: list[dict[str, float]] = []
        self.eval_history: list[dict[str, float]] = []
        self.final_eval: dict[str, float] | None = None  # set when the run has finished
        self.logger = RunLogger(cfg, self.run_dir)
        save_config(cfg, self.run_dir / "config.yaml")

    # ------------------------------------------------------------------ resume
    @classmethod
    def resume(cls, run_dir: str | Path) -> Trainer:
        """Rebuild the run in ``run_dir`` from its latest checkpoint.

        Raises:
            CheckpointError: the checkpoint is damaged, incomplete or lacks a key.
            ConfigError: the run folder's ``config.yaml`` was edited: it no longer matches the
                config the checkpoint trained with.
            RunFolderError: another process writes to ``run_dir``.
        """
        state, buffer_dir = load_checkpoint(run_dir, require=STATE_KEYS)
        if buffer_dir is None and state.get("final_eval") is None:  # to train on: none removed
            load_checkpoint(run_dir, need_buffer=True)
        replay = read_replay(buffer_dir) if buffer_dir is not None else None
        cfg = config_from_dict(state["config"])
        check_same_config(cfg, Path(run_dir) / "config.yaml")
        trainer = cls(cfg, run_dir, resume=True)
        try:
            trainer.load_state_dict(state, replay)
        except BaseException:
            trainer.close()
            raise
        return trainer

    def close(self) -> None:
        """Release the run folder (:meth:`train` does it when it ends)."""
        self._release()

    def state_dict(self) -> dict[str, Any]:
        """Everything a bit-for-bit resume needs (tensors, numbers, strings: ``weights_only``).

        With a collector process the envs live there: their state is not saved, a resumed run
        starts new episodes, and the last ``n - 1`` steps of each env, whose n-step windows
        would need the old episodes, are dropped (everything else resumes as saved)."""
        if self.asynchronous:
            env_state, carrier = {}, {}
        else:
            env_state = self.env.state_dict()
            carrier = self.collector._carrier.exclude("collector").to_dict()
        return {
            "format": CHECKPOINT_FORMAT,
            "config": config_to_dict(self.cfg),
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "explorer": self.explorer.state_dict(),
            "env": env_state,
            "carrier": carrier,
            "nstep": self.nstep.state_dict(),
            "metrics": self.metrics.state_dict(),
            "counters": {
                "frames": self.frames,
                "updates": self.updates,
                "train_time": self.train_time,
                "last_log": self.last_log,
                "last_eval": self.last_eval,
                "last_ckpt": self.last_ckpt,
                "beta": self._beta(),
            },
            "history": self.history,
            "update_stats": [{k: v.cpu() for k, v in u.items()} for u in self.update_stats],
            "eval_history": self.eval_history,
            "final_eval": self.final_eval,
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": _numpy_state_to_dict(np.random.get_state()),
                "python": _python_state_to_list(random.getstate()),
                "buffer": self.buffer_rng.get_state(),
            },
        }

    def load_state_dict(self, state: dict[str, Any], replay: dict[str, Any] | None) -> None:
        """Restore :meth:`state_dict` (and the replay buffer ``read_replay`` read, if saved)."""
        self.loss_module.load_state_dict(state["loss_module"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.explorer.load_state_dict(state["explorer"])
        envs_restored = bool(state["carrier"]) and not self.asynchronous
        if envs_restored:
            self.env.load_state_dict(state["env"])
            carrier = TensorDict.from_dict(state["carrier"], batch_size=self.env.batch_size)
            self.collector._carrier.update(carrier.to(self.collector._carrier.device))
            self.nstep.load_state_dict(state["nstep"])
        else:  # new episodes: the steps waiting for their window belong to no env any more
            self.nstep.reset()
        self.metrics.load_state_dict(state["metrics"])
        c = state["counters"]
        self.frames, self.updates, self.train_time = c["frames"], c["updates"], c["train_time"]
        self.last_log, self.last_eval, self.last_ckpt = (
            c["last_log"],
            c["last_eval"],
            c["last_ckpt"],
        )
        self.history = list(state["history"])
        self.update_stats = [
            {k: v.to(self.device) for k, v in u.items()} for u in state.get("update_stats", [])
        ]
        self.eval_history = list(state["eval_history"])
        self.final_eval = state.get("final_eval")
        if replay is not None:
            restore_replay(self.buffer, replay)
        self._set_beta(c["beta"])
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        np.random.set_state(_numpy_state_from_dict(rng["numpy"]))
        random.setstate(_python_state_from_list(rng["python"]))
        self.buffer_rng.set_state(rng["buffer"])
        self.logger.restore(self.history, self.eval_history, self.frames)

    def save(self, name: str | None = None) -> Path:
        """Write a checkpoint of everything needed to resume bit-for-bit."""
        name = name or f"ckpt-{self.frames:010d}"
        keep = self.cfg.checkpoint.keep_buffer and len(self.buffer) > 0
        write = functools.partial(save_replay, self.buffer) if keep else None
        path = save_checkpoint(self.run_dir, name, self.state_dict(), write)
        prune_checkpoints(self.run_dir, self.cfg.checkpoint.keep_last)
        return path

    # ------------------------------------------------------------------ loop
    def _progress(self) -> float:
        """How far the run is, in ``[0, 1]``: the larger of its frame and its time budget shares."""
        cfg = self.cfg
        by_time = self.train_time / cfg.time_budget_s if cfg.time_budget_s > 0 else 0.0
        return min(1.0, max(self.frames / cfg.total_frames, by_time))

    def _beta(self) -> float:
        sampler = getattr(self.buffer, "_sampler", None)
        return float(getattr(sampler, "beta", 0.0))

    def _set_beta(self, beta: float) -> None:
        sampler = getattr(self.buffer, "_sampler", None)
        if hasattr(sampler, "beta"):
            sampler.beta = beta

    def _anneal_beta(self) -> None:
        r = self.cfg.replay
        frac = min(1.0, self.frames / max(1, self.cfg.total_frames))
        self._set_beta(r.beta_start + frac * (r.beta_end - r.beta_start))

    def _update(self) -> dict[str, float]:
        sample = self.buffer.sample().to(self.device)
        out = self.loss_module(sample)
        loss = out["loss"]
        if not torch.isfinite(loss):
            path = self.save("ckpt-before-nonfinite")
            raise NonFiniteLossError(
                f"the loss became {loss.item()} at update {self.updates} (frame {self.frames}); "
                f"a checkpoint from before this update is in {path}. Values: "
                + ", ".join(f"{k}={v.item():.4g}" for k, v in out.items())
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.optim.grad_clip > 0:
            gn = torch.nn.utils.clip_grad_norm_(
                self.loss_module.parameters(), self.cfg.optim.grad_clip
            )
        else:
            gn = torch.zeros(())
        self.optimizer.step()
        self.scheduler.step()
        self.buffer.update_tensordict_priority(sample)
        if self.target_updater is not None:
            self.target_updater.step()
        self.updates += 1
        stats = {k: v.detach() for k, v in out.items()}
        stats["grad_norm"] = gn.detach()
        return stats

    def _done(self) -> bool:
        cfg = self.cfg
        return self.frames >= cfg.total_frames or (
            cfg.time_budget_s > 0 and self.train_time >= cfg.time_budget_s
        )

    def train(self) -> dict[str, Any]:
        """Run until ``total_frames`` or ``time_budget_s``; return the final summary.

        Raises:
            TrainingInterrupted: SIGINT or SIGTERM arrived during training; the batch under
                way was finished and a checkpoint written (the final evaluation is left to
                the resumed run).

        A finished run (resumed after its final checkpoint) returns that summary at once:
        no batch is collected and nothing is written. The run folder is released at the end."""
        try:
            if self.final_eval is None:
                self._train()
            return {"train": self.metrics.summary(), "eval": self.final_eval, "frames": self.frames}
        finally:
            self.close()

    def _train(self) -> None:
        cfg = self.cfg
        bar = _progress(cfg, self.frames)
        t_start = time.perf_counter() - self.train_time
        with _StopRequests() as stop:
            try:
                self._collect(stop, bar, t_start)
            finally:
                if bar is not None:
                    bar.close()
                if self.asynchronous:
                    self.collector.shutdown()
            if stop.signum is not None:
                raise TrainingInterrupted(stop.signum, self.frames, self.save())
        self.final_eval = {k: float(v) for k, v in self.run_eval(gif=cfg.eval.gif).items()}
        self.last_ckpt = self.frames
        self.save()
        self.logger.finish()

    def _batches(self, stop: _StopRequests):
        """The collector's batches until training is done or a stop is requested.

        A collector process stopped by the same signal (Ctrl-C reaches the whole process
        group) makes the collector raise; with a stop requested that ends the batches too: the
        learner's state is whole at every batch boundary."""
        if self._done():
            return
        batches = iter(self.collector)
        while stop.signum is None:
            try:
                batch = next(batches)
            except StopIteration:
                return
            except Exception:
                if stop.signum is None:
                    raise
                return
            yield batch

    def _collect(self, stop: _StopRequests, bar: Any, t_start: float) -> None:
        cfg = self.cfg
        for batch in self._batches(stop):
            n = batch.numel()
            self.frames += n
            self.explorer.step(n)
            self.metrics.add(batch)
            transitions = self.nstep(batch)
            if transitions.shape[0]:  # n-step windows longer than a batch fill up first
                self.buffer.extend(transitions.to(self.device))
            if len(self.buffer) >= max(cfg.replay.warmup_frames, cfg.replay.batch_size):
                self._anneal_beta()
                for _ in range(cfg.optim.updates_per_batch):
                    self.update_stats.append(self._update())
            if self.asynchronous:
                self.collector.update_policy_weights_()
            self.train_time = time.perf_counter() - t_start
            done = self._done()
            if self.frames - self.last_log >= cfg.logging.interval_frames or done:
                self._log(self.update_stats, bar)
                self.update_stats = []
            if cfg.eval.interval_frames and (
                self.frames - self.last_eval >= cfg.eval.interval_frames
            ):
                self.run_eval()
            if (
                cfg.checkpoint.interval_frames
                and self.frames - self.last_ckpt >= cfg.checkpoint.interval_frames
                and not done  # the final checkpoint follows, under the same name
            ):
                self.last_ckpt = self.frames
                self.save()
            if bar is not None:
                bar.update(n)
            if done:
                break

    def _log(self, update_stats: list[dict[str, torch.Tensor]], bar: Any) -> None:
        self.last_log = self.frames
        row: dict[str, float] = {
            "frames": float(self.frames),
            "updates": float(self.updates),
            "time_s": self.train_time,
            "fps": self.frames / max(self.train_time, 1e-9),
            "eps": float(self.explorer.eps),
            "beta": self._beta(),
            "lr": self.optimizer.param_groups[0]["lr"],
        }
        row.update({f"train/{k}": v for k, v in self.metrics.summary().items()})
        if update_stats:
            keys = update_stats[0].keys()
            for k in keys:
                values = torch.stack([s[k].float() for s in update_stats])
                row[f"loss/{k}"] = values.mean().item()
        self.history.append(row)
        self.logger.log(row, step=self.frames)
        if bar is not None:
            key = self.metrics.headline
            bar.set_postfix(
                {key: f"{row.get(f'train/{key}', math.nan):.3g}"},
                eps=f"{row['eps']:.2f}",
                fps=f"{row['fps']:.0f}",
            )

    def run_eval(self, gif: bool = False) -> dict[str, float]:
        """Greedy evaluation on ``cfg.eval.map`` with the same goal sequence every time."""
        self.last_eval = self.frames
        env = builders.make_env(self.cfg, train=False)
        state = _rng_snapshot()
        try:
            result = evaluate(env, self.greedy_policy, self.cfg.eval.steps, self.cfg.env.name)
            if gif:
                builders.write_gif(self.cfg, self.greedy_policy, self.run_dir / "eval.gif")
        finally:
            _rng_restore(state)
            env.close()
        row = {"frames": float(self.frames), **{f"eval/{k}": float(v) for k, v in result.items()}}
        self.eval_history.append(row)
        self.logger.log(row, step=self.frames, eval=True)
        return result


# ---------------------------------------------------------------------------------------------
def _async_collector_kwargs() -> dict[str, Any]:
    """One collector process; it reads the learner's weights in shared memory (non-atomic, so
    every optimizer step is visible at once, and ``update_policy_weights_`` is cheap). The
    learner does not wait for the process to acknowledge an update (``sync=False``): a process
    stopped by the signal that stops the learner (Ctrl-C, ``kill`` of the process group)
    never answers, and a wait for it would hang the learner before its checkpoint."""
    from torchrl.weight_update import SharedMemWeightSyncScheme

    return {
        "num_collectors": 1,
        "sync": False,
        "weight_sync_schemes": {"policy": SharedMemWeightSyncScheme(sync=False, atomic=False)},
    }


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % (2**32))
    random.seed(seed)


def _rng_snapshot() -> tuple:
    return torch.get_rng_state(), np.random.get_state(), random.getstate()


def _rng_restore(state: tuple) -> None:
    torch.set_rng_state(state[0])
    np.random.set_state(state[1])
    random.setstate(state[2])


def _numpy_state_to_dict(state: tuple) -> dict:
    return {
        "name": state[0],
        "keys": torch.from_numpy(state[1].astype(np.int64)),
        "pos": int(state[2]),
        "has_gauss": int(state[3]),
        "gauss": float(state[4]),
    }


def _numpy_state_from_dict(d: dict) -> tuple:
    keys = d["keys"].numpy().astype(np.uint32)
    return (d["name"], keys, d["pos"], d["has_gauss"], d["gauss"])


def _python_state_to_list(state: tuple) -> list:
    return [state[0], list(state[1]), state[2]]


def _python_state_from_list(s: list) -> tuple:
    return (s[0], tuple(s[1]), s[2])


def _progress(cfg: TrainConfig, initial: int):
    if not cfg.logging.progress:
        return None
    from tqdm.auto import tqdm

    # under a time budget the frame total is only a cap: count frames without a fake percentage
    total = None if cfg.time_budget_s > 0 else cfg.total_frames
    return tqdm(total=total, initial=initial, unit="frame", dynamic_ncols=True)
