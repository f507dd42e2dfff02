"""One run of a sweep: train (or continue) it, evaluate it greedily, write ``result.json``.

:func:`execute_run` runs in a worker process, a Ray task or in-process. A run is finished when
its ``result.json`` exists; a run with a checkpoint is continued with
:meth:`Trainer.resume <torchrl_gdq.train.Trainer.resume>` (bit-exact); a run killed before its
first checkpoint starts afresh.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import socket
import time
import traceback
from pathlib import Path
from typing import Any

from torchrl_gdq.bench.protocol import RunSpec, SweepError
from torchrl_gdq.bench.provenance import machine_info

__all__ = [
    "ERROR_FILE",
    "RESULT_FILE",
    "WORKER_FILE",
    "check_same_config",
    "execute_run",
    "run_progress",
    "run_wall_time_s",
]

RESULT_FILE = "result.json"  # the marker of a finished run
ERROR_FILE = "error.json"  # the traceback of the last failed attempt
WORKER_FILE = "worker"  # "<host>:<pid>" of the process running the run, while it runs
RESULT_FORMAT = 1
# config sections that may differ between the sweep and a run it continues (paths, display)
_IGNORED_IN_COMPARISON = ("logging", "threads", "device")


def run_progress(run_dir: str | Path) -> str:
    """Where a run folder stands: ``"finished"``, ``"continues"`` (from its checkpoint) or
    ``"new"``."""
    run_dir = Path(run_dir)
    if (run_dir / RESULT_FILE).is_file():
        return "finished"
    return "continues" if (run_dir / "latest").is_file() else "new"


def check_same_config(spec: RunSpec, stored: dict[str, Any], what: str) -> None:
    from torchrl_gdq.train.config import config_changes, config_from_dict

    changes = config_changes(config_from_dict(spec.config), config_from_dict(stored))
    diff = [
        f"{key}: {theirs!r} in the folder, {ours!r} in the sweep"
        for key, (ours, theirs) in changes.items()
        if key.split(".")[0] not in _IGNORED_IN_COMPARISON
    ]
    if diff:
        raise SweepError(
            f"run {spec.name}: its {what} was made with another config ("
            + "; ".join(diff[:5])
            + (" ..." if len(diff) > 5 else "")
            + "). Use a new results folder, or delete that run folder to redo it."
        )


def _read_state(run_dir: Path) -> dict[str, Any] | None:
    """The latest checkpoint's state, or None when the run has no usable checkpoint."""
    from torchrl_gdq.train.checkpoint import CheckpointError, load_checkpoint

    if not (run_dir / "latest").is_file():
        return None
    try:
        state, _ = load_checkpoint(run_dir)
    except CheckpointError:
        return None
    return state


def _training_done(cfg, counters: dict[str, Any]) -> bool:
    return counters["frames"] >= cfg.total_frames or (
        cfg.time_budget_s > 0 and counters["train_time"] >= cfg.time_budget_s
    )


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float))
    os.replace(tmp, path)


def run_wall_time_s(result: dict[str, Any]) -> float:
    """A finished run's wall time in seconds over all its attempts, from its ``result.json``:
    at least its whole training time, however often it was continued."""
    return max(float(result["wall_time_s"]), float(result["train_time_s"]))


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Train (or continue, or skip) one run, evaluate it greedily, write ``result.json``.

    ``result.json``'s ``wall_time_s`` is this attempt's wall time plus the training time of the
    earlier attempts up to the checkpoint it continued from.

    Returns:
        ``{"name", "status", "resumed_from"}`` with ``status`` one of ``skipped`` (it was
        finished), ``started``, ``resumed`` (continued from a checkpoint at ``resumed_from``
        frames) or ``evaluated`` (its training was complete; only the evaluation was missing).

    While it runs, ``worker`` in the run folder names the process (``<host>:<pid>``). On an
    exception, ``error.json`` (message and traceback) is written in the run folder and the
    exception is raised again; the checkpoints stay, so the next sweep continues the run.
    """
    run_dir = Path(spec.run_dir)
    if (run_dir / RESULT_FILE).is_file():
        return {"name": spec.name, "status": "skipped", "resumed_from": None}
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / WORKER_FILE).write_text(f"{socket.gethostname()}:{os.getpid()}\n")
    try:
        out = _execute(spec, run_dir)
        (run_dir / WORKER_FILE).unlink(missing_ok=True)
        return out
    except BaseException as err:
        with contextlib.suppress(OSError):
            _write_json(
                run_dir / ERROR_FILE,
                {
                    "name": spec.name,
                    "error": f"{type(err).__name__}: {err}",
                    "traceback": traceback.format_exc(),
                    "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                },
            )
        raise


def _execute(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    import torch

    from torchrl_gdq.train import evaluate_checkpoint
    from torchrl_gdq.train.config import config_from_dict, config_to_dict

    torch.set_num_threads(1)
    cfg = config_from_dict(spec.config)
    wall_start = time.perf_counter()
    state = _read_state(run_dir)
    resumed_from = None
    earlier_train_time = 0.0  # what earlier attempts trained, up to the checkpoint continued
    from torchrl_gdq.train import Trainer

    if state is not None:
        check_same_config(spec, state["config"], "checkpoint")
        earlier_train_time = float(state["counters"]["train_time"])
        if _training_done(cfg, state["counters"]):
            status = "evaluated"
        else:
            status, resumed_from = "resumed", int(state["counters"]["frames"])
            trainer = Trainer.resume(run_dir)
            trainer.train()
            del trainer
    else:
        # nothing usable in the folder (killed before its first checkpoint): start afresh
        for path in run_dir.iterdir():
            if path.name not in (ERROR_FILE, WORKER_FILE):
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        status = "started"
        trainer = Trainer(cfg, run_dir)
        trainer.train()
        del trainer
    state = _read_state(run_dir)
    if state is None:  # pragma: no cover - train() always ends with a checkpoint
        raise SweepError(f"run {spec.name} finished training without a readable checkpoint")
    ckpt_name = (run_dir / "latest").read_text().strip()

    ev = spec.evaluation
    evals = {}
    for map_ in ev.maps:
        evals[map_] = evaluate_checkpoint(
            run_dir, map=map_, steps=ev.steps, num_envs=ev.num_envs, seed=ev.seed
        )
    history = state["history"]
    last = history[-1] if history else {}
    c = state["counters"]
    result = {
        "format": RESULT_FORMAT,
        "name": spec.name,
        "env": cfg.env.name,
        "algo": spec.algo,
        "n_robots": spec.n_robots,
        "seed": spec.seed,
        "map": spec.map,
        "frames": int(c["frames"]),
        "updates": int(c["updates"]),
        "train_time_s": float(c["train_time"]),
        "epochs_per_robot": float(last.get("train/epochs", float("nan"))) / spec.n_robots,
        "train": {k[6:]: float(v) for k, v in last.items() if k.startswith("train/")},
        "eval": {m: {k: float(v) for k, v in r.items()} for m, r in evals.items()},
        "evaluation": {**dataclasses.asdict(ev), "maps": list(ev.maps)},
        "status": status,
        "resumed_from": resumed_from,
        "checkpoint": ckpt_name,
        "wall_time_s": time.perf_counter() - wall_start + earlier_train_time,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": machine_info(),
        "config": config_to_dict(cfg),
    }
    _write_json(run_dir / RESULT_FILE, result)
    (run_dir / ERROR_FILE).unlink(missing_ok=True)
    if not spec.keep_final_buffer:
        buffer = run_dir / ckpt_name / "buffer"
        if buffer.is_dir():
            doomed = buffer.with_name(".buffer-deleting")
            os.replace(buffer, doomed)
            shutil.rmtree(doomed, ignore_errors=True)
    return {"name": spec.name, "status": status, "resumed_from": resumed_from}
