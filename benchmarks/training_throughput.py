"""Env steps per second of the full training loop: a baseline revision, this checkout, TorchRL.

Each run trains for ``--seconds`` (``time_budget_s``) in a fresh child process and reports
``frames / train_time`` (env steps per second of wall time, construction excluded) and
updates per second, at ``algo=gdq`` with the config defaults (16 envs, 128 frames per batch,
4 updates per batch, replay batch 256) and each ``--robots`` count. The update-to-data ratio is
the same in every column, so env steps per second is learning speed per wall-clock second.

Columns (``--columns``), trained interleaved A B C A B C, medians and ratios:

- **baseline**: ``torchrl_gdq.train.Trainer`` of the package at ``--baseline REV``, checked out
  by ``git worktree add --detach`` into a temporary folder (removed at the end) and imported
  from there (the child prints the ``torchrl_gdq`` it imported).
- **candidate**: the same with this checkout's package.
- **torchrl**: the loop of TorchRL's ``sota-implementations/multiagent/qmix_vdn.py`` on this
  package's navigation env (``make_env``, ``env.flat_actions=true``: one categorical action
  of 25 joint choices per robot): an in-process ``Collector``, ``QValueModule`` +
  ``EGreedyModule``, ``QMixerLoss`` + ``VDNMixer`` on the team reward (the robots' mean, root
  ``("next", "reward")``, as the reference writes it) and the root done / terminated (the
  horizon only: a robot's collision ends nothing for the team), ``SoftUpdate`` (``algo.tau``),
  Adam (``optim.lr``, torchrl's default implementation as in the reference; the trainer's is
  fused) with ``clip_grad_norm_`` (``optim.grad_clip``), ``optim.updates_per_batch`` updates of
  ``replay.batch_size`` per batch after ``replay.warmup_frames``, and the training network
  (``MultiAgentDuelingNet``: 35-128-128 ReLU, 64-wide V / A streams, independent parameters
  per robot). It differs from the trainer in what it stores and fits: whole collector batches
  (every key) in a ``TensorDictReplayBuffer(LazyTensorStorage(replay.capacity))`` sampled
  uniformly with ``RandomSampler`` (the reference's ``SamplerWithoutReplacement`` makes epochs
  over a buffer that holds one batch; over a growing replay memory uniform sampling is the
  off-policy standard, and the trainer's ``replay.prioritized=false``), one-step TD targets
  and a squared error, against the trainer's prioritized replay of n-step returns, double Q and
  GDQ's estimator. The reference's ``RewardSum`` (logging) is left out: a plain
  ``TransformedEnv`` applies torchrl's root-prevails reset rule again and drops the env's
  per-robot respawns (``envs.compat.NestedResetMixin``). It always collects in process, like
  the reference.

The ``key=value`` overrides reach every column's config (the torchrl column reads its env,
batch, replay, optimiser, exploration, ``algo.gamma``, ``algo.tau``, ``threads`` and ``seed``
from it and ignores ``collector_processes``); ``--robots`` sets ``env.n_robots``.

``--collector-ab`` also trains this checkout with ``collector_processes=0`` and ``=1`` (the envs
and the acting policy in a second process that reads the learner's weights from shared
memory), A B A B. ``--profile`` times each stage of one in-process run of this checkout per
robot count: the env's step and reset, acting, the n-step windows, replay extend and sample,
the loss forward, backward with clipping, Adam, the priority update, the target update, the
metrics; what no timer covers is the collector's TensorDict plumbing and logging.

Usage::

    python benchmarks/training_throughput.py                        # main, this checkout, torchrl
    python benchmarks/training_throughput.py --baseline HEAD~3 --robots 4
    python benchmarks/training_throughput.py collector_processes=1 --columns candidate torchrl
    python benchmarks/training_throughput.py --columns --profile --collector-ab --robots 4

Cost: each run is ``--seconds`` plus about 10 s of start-up, construction and the final
evaluation and checkpoint: ``columns x robot counts x --repeats`` runs, about 15 min with the
defaults on 2 cores (3 x 2 x 2 runs of 60 s); ``--collector-ab`` adds
``2 x robot counts x --repeats`` runs, ``--profile`` one per robot count.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
QUIET = [
    "eval.interval_frames=0",
    "eval.steps=10",
    "eval.num_envs=1",
    "eval.gif=false",
    "checkpoint.interval_frames=0",
    "logging.progress=false",
    "total_frames=100000000",
]
MAIN_JOB = ["algo=gdq"]  # the rest of the main job's settings are the config defaults
RESULT = "RESULT "  # a child's result line: this prefix, then JSON


# ------------------------------------------------------------------------- child processes
def _config(overrides: list[str], seconds: float, *extra: str):
    from torchrl_gdq.train import load_config

    return load_config(overrides=[*QUIET, *overrides, f"time_budget_s={seconds}", *extra])


def trainer_run(overrides: list[str], seconds: float) -> dict[str, Any]:
    """One ``Trainer(cfg, run_dir).train()`` of ``seconds``: frames, train_time, updates.

    Uses only ``Trainer`` and ``load_config``, so that it runs on any revision."""
    from torchrl_gdq.train import Trainer

    cfg = _config(overrides, seconds)
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(cfg, run_dir)
        tr.train()
        return {"frames": tr.frames, "train_time": tr.train_time, "updates": tr.updates}


def torchrl_run(overrides: list[str], seconds: float) -> dict[str, Any]:
    """TorchRL's ``qmix_vdn.py`` loop (VDN) on the navigation env for ``seconds``."""
    import torch
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torch import nn
    from torchrl.collectors import Collector
    from torchrl.data import Categorical, Composite, LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import RandomSampler
    from torchrl.modules import EGreedyModule, QValueModule, SafeSequential
    from torchrl.modules.models.multiagent import VDNMixer
    from torchrl.objectives import SoftUpdate, ValueEstimators
    from torchrl.objectives.multiagent.qmixer import QMixerLoss

    from torchrl_gdq.modules import MultiAgentDuelingNet
    from torchrl_gdq.train.builders import make_env

    cfg = _config(overrides, seconds, "env.flat_actions=true")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    env = make_env(cfg, train=True)
    n, obs_dim = cfg.env.n_robots, env.full_observation_spec["agents", "observation"].shape[-1]
    choices = 25  # the flat index ang * 5 + lin

    class ActionValues(nn.Module):
        """The dueling net's action values of its one branch: ``[*B, N, 25]``."""

        def __init__(self) -> None:
            super().__init__()
            self.net = MultiAgentDuelingNet(
                obs_dim,
                n,
                1,
                choices,
                num_cells=(128, 128),
                activation_class=nn.ReLU,
                head_cells=(64,),
            )

        def forward(self, observation: torch.Tensor) -> torch.Tensor:
            return self.net(observation)[2].squeeze(-2)

    module = TensorDictModule(
        ActionValues(), in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")]
    )
    # the env takes [*B, N, 1]; QValueModule's argmax gives [*B, N], reshaped to the spec's
    spec = Composite(agents=Composite(action=Categorical(choices, shape=(n, 1)), shape=(n,)))
    value_module = QValueModule(
        action_value_key=("agents", "action_value"),
        out_keys=[env.action_key, ("agents", "action_value"), ("agents", "chosen_action_value")],
        spec=spec,
        action_space=None,
        strict_shape="auto",
    )
    qnet = SafeSequential(module, value_module)
    x = cfg.exploration
    qnet_explore = TensorDictSequential(
        qnet,
        EGreedyModule(
            eps_init=x.eps_start,
            eps_end=x.eps_end,
            annealing_num_steps=x.anneal_frames,
            action_key=env.action_key,
            spec=env.full_action_spec_unbatched,
        ),
    )
    mixer = TensorDictModule(
        VDNMixer(n_agents=n, device=cfg.device),
        in_keys=[("agents", "chosen_action_value")],
        out_keys=["chosen_action_value"],
    )
    collector = Collector(
        env,
        qnet_explore,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=-1,
        auto_register_policy_transforms=False,  # torchrl 0.15's behaviour, without its warning
    )
    replay_buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.replay.capacity),
        sampler=RandomSampler(),
        batch_size=cfg.replay.batch_size,
    )
    loss_module = QMixerLoss(qnet, mixer, delay_value=True)
    loss_module.set_keys(
        action_value=("agents", "action_value"),
        local_value=("agents", "chosen_action_value"),
        global_value="chosen_action_value",
        action=env.action_key,
    )
    loss_module.make_value_estimator(ValueEstimators.TD0, gamma=cfg.algo.gamma)
    target_net_updater = SoftUpdate(loss_module, eps=1 - cfg.algo.tau)
    optim = torch.optim.Adam(loss_module.parameters(), cfg.optim.lr)
    warmup = max(cfg.replay.warmup_frames, cfg.replay.batch_size)

    frames = updates = 0
    start = time.perf_counter()
    for tensordict_data in collector:
        # the team reward at the root, as the reference writes it
        tensordict_data.set(
            ("next", "reward"), tensordict_data.get(("next", env.reward_key)).mean(-2)
        )
        del tensordict_data["next", env.reward_key]
        current_frames = tensordict_data.numel()
        frames += current_frames
        replay_buffer.extend(tensordict_data.reshape(-1))
        if len(replay_buffer) >= warmup:
            for _ in range(cfg.optim.updates_per_batch):
                loss_vals = loss_module(replay_buffer.sample())
                loss_vals["loss"].backward()
                torch.nn.utils.clip_grad_norm_(loss_module.parameters(), cfg.optim.grad_clip)
                optim.step()
                optim.zero_grad()
                target_net_updater.step()
                updates += 1
        qnet_explore[1].step(frames=current_frames)
        collector.update_policy_weights_()
        if time.perf_counter() - start >= seconds:
            break
    train_time = time.perf_counter() - start
    collector.shutdown()
    env.close()
    return {"frames": frames, "train_time": train_time, "updates": updates}


class Timers:
    """Seconds spent in each wrapped callable, by stage name."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    def wrap(self, name: str, fn: Callable) -> Callable:
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - t0

        return timed

    def patch(self, obj: Any, attr: str, name: str) -> None:
        setattr(obj, attr, self.wrap(name, getattr(obj, attr)))


class _TimedCall:
    """A callable object (the n-step builder) whose ``__call__`` is timed."""

    def __init__(self, inner: Any, timed: Callable) -> None:
        self._inner, self._timed = inner, timed

    def __call__(self, *args, **kwargs):
        return self._timed(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def profile_run(overrides: list[str], seconds: float) -> dict[str, Any]:
    """Time each stage of one in-process ``Trainer`` run: seconds per stage of ``train_time``."""
    from torchrl_gdq.train import Trainer

    cfg = _config(overrides, seconds, "collector_processes=0")
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(cfg, run_dir)
        t = Timers()
        t.patch(tr.env, "_step", "env step (physics, lidar)")
        t.patch(tr.env, "_reset", "env reset (respawns)")
        t.patch(tr.policy, "forward", "acting (policy forward)")
        t.patch(tr.metrics, "add", "metrics")
        t.patch(tr.buffer, "extend", "replay extend")
        t.patch(tr.buffer, "sample", "replay sample")
        t.patch(tr.loss_module, "forward", "loss forward")
        t.patch(tr.optimizer, "step", "Adam step")
        t.patch(tr.buffer, "update_tensordict_priority", "priority update")
        t.patch(tr.target_updater, "step", "target update")
        t.patch(tr, "_update", "_update")
        tr.nstep = _TimedCall(tr.nstep, t.wrap("n-step windows", tr.nstep.__call__))
        tr.train()
        total, frames, updates = tr.train_time, tr.frames, tr.updates
    s = dict(t.seconds)
    update_parts = (
        "replay sample",
        "loss forward",
        "Adam step",
        "priority update",
        "target update",
    )
    s["backward + clipping"] = s.pop("_update") - sum(s.get(k, 0.0) for k in update_parts)
    s["collector plumbing, logging"] = total - sum(s.values())
    return {"frames": frames, "train_time": total, "updates": updates, "stages_s": s}


WORKERS = {"trainer": trainer_run, "torchrl": torchrl_run, "profile": profile_run}


def worker(mode: str, root: Path, seconds: float, overrides: list[str]) -> None:
    """The child: check which ``torchrl_gdq`` it imports, run, print one result line."""
    import torchrl_gdq

    package = Path(torchrl_gdq.__file__).resolve()
    if not package.is_relative_to(root.resolve()):
        raise SystemExit(f"imported torchrl_gdq from {package}, expected it under {root}")
    print(f"# torchrl_gdq from {package}", flush=True)
    out = WORKERS[mode](overrides, seconds)
    out["frames_per_s"] = out["frames"] / out["train_time"]
    out["updates_per_s"] = out["updates"] / out["train_time"]
    out["package"] = str(package)
    print(RESULT + json.dumps(out), flush=True)


# ------------------------------------------------------------------------- the parent
@dataclass
class Column:
    """What one column runs: a worker mode, the package root it imports, extra overrides."""

    mode: str
    root: Path
    overrides: list[str] = field(default_factory=list)


def run_child(column: Column, seconds: float, overrides: list[str]) -> dict[str, Any]:
    """One run in a fresh process with ``PYTHONPATH=column.root``; its result line as a dict."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", column.mode]
    cmd += ["--root", str(column.root), "--seconds", str(seconds), "--"]
    cmd += [*overrides, *column.overrides]
    env = {**os.environ, "PYTHONPATH": str(column.root), "WANDB_MODE": "offline"}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=seconds + 600)
    lines = proc.stdout.splitlines()
    results = [line[len(RESULT) :] for line in lines if line.startswith(RESULT)]
    if proc.returncode or not results:
        raise RuntimeError(
            f"{shlex.join(cmd)} failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n"
            f"{proc.stderr[-3000:]}"
        )
    return json.loads(results[-1])


def compare(
    title: str,
    columns: dict[str, Column],
    ratios: list[tuple[str, str]],
    overrides: list[str],
    robots: list[int],
    seconds: float,
    repeats: int,
) -> dict[str, Any]:
    """Every column trained ``repeats`` times per robot count, interleaved A B C A B C; the
    medians and ratios printed as one markdown table per robot count."""
    out: dict[str, Any] = {}
    for n in robots:
        runs: dict[str, list[dict[str, Any]]] = {name: [] for name in columns}
        for _ in range(repeats):
            for name, column in columns.items():
                r = run_child(column, seconds, [*MAIN_JOB, *overrides, f"env.n_robots={n}"])
                if not runs[name]:
                    print(f"# {name}: torchrl_gdq from {r['package']}", flush=True)
                runs[name].append(r)
        med = {
            name: {
                m: statistics.median(r[m] for r in rs) for m in ("frames_per_s", "updates_per_s")
            }
            for name, rs in runs.items()
        }
        print(
            f"\n## {title}, N = {n} ({repeats} x interleaved, {seconds:.0f} s each)\n\n"
            "| column | env steps/s (median) | updates/s | all runs (env steps/s) |\n"
            "|---|---|---|---|"
        )
        for name, rs in runs.items():
            all_runs = ", ".join(f"{r['frames_per_s']:.0f}" for r in rs)
            m = med[name]
            print(f"| {name} | {m['frames_per_s']:.0f} | {m['updates_per_s']:.1f} | {all_runs} |")
        ratio = {
            f"{a} / {b}": med[a]["frames_per_s"] / med[b]["frames_per_s"]
            for a, b in ratios
            if a in med and b in med
        }
        if ratio:
            print("\n" + "; ".join(f"{k}: {v:.2f}x" for k, v in ratio.items()), flush=True)
        out[str(n)] = {"runs": runs, "median": med, "ratio": ratio}
    return out


@contextlib.contextmanager
def worktree(rev: str) -> Iterator[tuple[Path, str]]:
    """``rev`` checked out (detached) in a temporary folder, removed on exit or error."""
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="gdq-baseline-"))
    try:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tmp), commit],
            capture_output=True,
            check=True,
        )
        yield tmp, commit
    finally:
        git_remove = ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tmp)]
        if subprocess.run(git_remove, capture_output=True).returncode:
            shutil.rmtree(tmp, ignore_errors=True)
            subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], capture_output=True)


def print_profile(n: int, prof: dict[str, Any]) -> None:
    total = prof["train_time"]
    print(
        f"\n## Where the time goes, N = {n}: {total:.0f} s, {prof['frames']} env steps, "
        f"{prof['updates']} updates\n\n| stage | s | share | us per env step |\n|---|---|---|---|"
    )
    for name, sec in sorted(prof["stages_s"].items(), key=lambda kv: -kv[1]):
        print(f"| {name} | {sec:.1f} | {sec / total:.0%} | {1e6 * sec / prof['frames']:.0f} |")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("overrides", nargs="*", help="key=value config overrides for every column")
    p.add_argument("--baseline", default="main", help="git revision of the baseline column")
    p.add_argument(
        "--columns",
        nargs="*",
        choices=["baseline", "candidate", "torchrl"],
        default=["baseline", "candidate", "torchrl"],
        help="columns to train (none: only --profile / --collector-ab)",
    )
    p.add_argument("--seconds", type=float, default=60.0, help="training seconds per run")
    p.add_argument("--repeats", type=int, default=2, help="runs per column and robot count")
    p.add_argument("--robots", type=int, nargs="+", default=[4, 8], help="env.n_robots values")
    p.add_argument("--profile", action="store_true", help="time the stages of one run per N")
    p.add_argument(
        "--collector-ab", action="store_true", help="this checkout at collector_processes=0 and 1"
    )
    p.add_argument("--json", help="write every run, median and ratio to this file")
    p.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    p.add_argument("--root", type=Path, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        worker(a.worker, a.root, a.seconds, a.overrides)
        return {}
    if a.repeats < 1:
        p.error(f"--repeats must be >= 1, got {a.repeats}")

    sys.path.insert(0, str(ROOT))  # the parent reads this checkout's package too
    from torchrl_gdq.bench.sweep import cpu_model
    from torchrl_gdq.train import load_config

    threads = load_config(overrides=a.overrides).threads
    command = shlex.join(["python", "benchmarks/training_throughput.py", *sys.argv[1:]])
    out: dict[str, Any] = {
        "command": command,
        "overrides": a.overrides,
        "seconds": a.seconds,
        "repeats": a.repeats,
        "robots": a.robots,
        "machine": f"{cpu_model()}, {os.cpu_count()} cores",
        "torch_threads": threads,
        "load_average_start": os.getloadavg(),
    }
    print(
        f"# {out['machine']}; load average {os.getloadavg()[0]:.2f}; {threads} torch thread(s) "
        f"per process\n# {command}",
        flush=True,
    )
    with contextlib.ExitStack() as stack:
        columns = {"candidate": Column("trainer", ROOT), "torchrl": Column("torchrl", ROOT)}
        if "baseline" in a.columns:
            path, commit = stack.enter_context(worktree(a.baseline))
            columns["baseline"] = Column("trainer", path)
            out["baseline"] = {"rev": a.baseline, "commit": commit}
            print(f"# baseline: {a.baseline} = {commit}", flush=True)
        order = ("baseline", "candidate", "torchrl")
        chosen = {name: columns[name] for name in order if name in a.columns}
        if chosen:
            out["columns"] = compare(
                "Env steps per second",
                chosen,
                [("candidate", "baseline"), ("candidate", "torchrl")],
                a.overrides,
                a.robots,
                a.seconds,
                a.repeats,
            )
    if a.collector_ab:
        ab = {
            f"collector_processes={k}": Column("trainer", ROOT, [f"collector_processes={k}"])
            for k in (0, 1)
        }
        out["collector_processes"] = compare(
            "A collector process",
            ab,
            [("collector_processes=1", "collector_processes=0")],
            a.overrides,
            a.robots,
            a.seconds,
            a.repeats,
        )
    if a.profile:
        out["profile"] = {}
        for n in a.robots:
            overrides = [*MAIN_JOB, *a.overrides, f"env.n_robots={n}"]
            prof = run_child(Column("profile", ROOT), a.seconds, overrides)
            out["profile"][str(n)] = prof
            print_profile(n, prof)
    out["load_average_end"] = os.getloadavg()
    print(f"\n# load average at the end: {out['load_average_end'][0]:.2f}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
