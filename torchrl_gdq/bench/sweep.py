"""Sweeps: every unfinished run of a protocol, in local processes, in-process or on Ray.

Each run is a :class:`~torchrl_gdq.train.Trainer` in ``RESULTS_DIR/<run name>/`` (see
:mod:`torchrl_gdq.bench.protocol` for the protocol file and :mod:`torchrl_gdq.bench.run` for
one run). :func:`run_sweep` skips finished runs, continues a run that has a checkpoint and
starts the others. Runs go to local processes (``spawn``, one torch thread each) or, given an
address, to a Ray cluster (``pip install ray``; the results folder must then be on a file
system every node sees). A Ray worker that dies mid-run (killed, out of memory) is retried by
Ray, and the retry continues the run from its last checkpoint.

Example:
    >>> sweep = load_sweep("benchmarks/protocols/paper_defaults.yaml")  # doctest: +SKIP
    >>> summary = run_sweep(sweep, "runs/bench/paper_defaults", workers=2)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from torchrl_gdq.bench.protocol import (
    EvaluationSpec,
    RunSpec,
    SweepError,
    SweepSpec,
    load_sweep,
    plan_runs,
    run_name,
    sweep_from_dict,
)
from torchrl_gdq.bench.provenance import cpu_model
from torchrl_gdq.bench.run import (
    ERROR_FILE,
    RESULT_FILE,
    check_same_config,
    execute_run,
    run_progress,
)

__all__ = [
    "ERROR_FILE",
    "RESULT_FILE",
    "EvaluationSpec",
    "RunSpec",
    "SweepError",
    "SweepSpec",
    "SweepSummary",
    "cpu_model",
    "describe_plan",
    "execute_run",
    "load_sweep",
    "plan_runs",
    "run_name",
    "run_sweep",
    "sweep_from_dict",
]

STOP_GRACE_S = 120.0  # a stopped worker's time to write its run's checkpoint (N = 8: ~0.5 GB)
RAY_RETRIES = 2  # a Ray task whose worker died runs again: it continues from the last checkpoint


@dataclass
class SweepSummary:
    """What :func:`run_sweep` did, run names per outcome."""

    results_dir: Path
    runs: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # finished before this call
    started: list[str] = field(default_factory=list)  # trained from scratch
    resumed: list[str] = field(default_factory=list)  # continued from a checkpoint
    evaluated: list[str] = field(default_factory=list)  # training was done, only evaluated
    failed: dict[str, str] = field(default_factory=dict)  # name -> error message

    @property
    def ok(self) -> bool:
        return not self.failed


_PARENT_GONE = threading.Event()


def _exit_with_parent(poll_s: float = 1.0, grace_s: float = STOP_GRACE_S) -> None:
    """Stop this process within ``poll_s`` of its parent's death (``kill``, out of memory).

    Otherwise a worker of a killed sweep trains on to the end of its run, on a core that the
    next sweep counts as free, into a run folder that the next sweep takes over. The worker
    gets SIGTERM, so a run in training ends with a checkpoint
    (:class:`~torchrl_gdq.train.TrainingInterrupted`) and :func:`_in_worker` then exits;
    ``grace_s`` later it exits regardless.
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        _PARENT_GONE.set()
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker() -> None:
    """Each worker process: one torch thread, wandb offline, gone with the sweep."""
    _exit_with_parent()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    os.environ.setdefault("WANDB_MODE", "offline")
    import torch

    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)


def _in_worker(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a sweep's worker process. The worker exits after it when a signal
    stopped it (its run wrote a checkpoint) or its sweep is gone: it takes no other run."""
    try:
        return fn(*args)
    except KeyboardInterrupt:  # TrainingInterrupted, Ctrl-C
        os._exit(1)
    finally:
        if _PARENT_GONE.is_set():
            os._exit(1)


def _ray_execute(spec: RunSpec) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("WANDB_MODE", "offline")
    import torch

    torch.set_num_threads(1)
    return execute_run(spec)


# ---------------------------------------------------------------------------------------------
# The sweep
class _Progress:
    """tqdm bar over runs: done / running / left (and failed)."""

    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self.total, self.done, self.running, self.failed = total, done, 0, 0
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=done, unit="run", dynamic_ncols=True)
            self._post()

    def _post(self) -> None:
        if self.bar is not None:
            left = self.total - self.done - self.running - self.failed
            post = {"done": self.done, "running": self.running, "left": left}
            if self.failed:
                post["failed"] = self.failed
            self.bar.set_postfix(post)

    def start(self) -> None:
        self.running += 1
        self._post()

    def finish(self, ok: bool) -> None:
        self.running -= 1
        if ok:
            self.done += 1
            if self.bar is not None:
                self.bar.update(1)
        else:
            self.failed += 1
        self._post()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _lock(results_dir: Path) -> Path:
    """One sweep at a time per results folder (a stale lock of a dead process is taken over)."""
    lock = results_dir / ".sweep.lock"
    me = f"{socket.gethostname()}:{os.getpid()}"
    if lock.is_file():
        owner = lock.read_text().strip()
        host, _, pid = owner.partition(":")
        alive = False
        if host == socket.gethostname() and pid.isdigit():
            try:
                os.kill(int(pid), 0)
                alive = int(pid) != os.getpid()
            except OSError:
                alive = False
        if alive:
            raise SweepError(f"another sweep ({owner}) is running in {results_dir}")
    lock.write_text(me + "\n")
    return lock


def _record(summary: SweepSummary, out: dict[str, Any]) -> None:
    getattr(summary, out["status"]).append(out["name"])


def describe_plan(sweep: SweepSpec, runs: Sequence[RunSpec], results_dir: str | Path) -> str:
    """The dry-run text of a sweep: its runs, where each stands, and the protocol's stated cost."""
    progress = [run_progress(r.run_dir) for r in runs]
    lines = [
        f"{sweep.name}: {len(runs)} runs into {results_dir}: {progress.count('finished')} "
        f"finished, {progress.count('continues')} to continue, {progress.count('new')} to start"
    ]
    if sweep.cost:
        lines.append(f"cost: {sweep.cost}")
    lines += [
        f"  {r.name}" + ("" if p == "new" else f" ({p})")
        for r, p in zip(runs, progress, strict=True)
    ]
    return "\n".join(lines)


def run_sweep(
    sweep: SweepSpec | str | Path,
    results_dir: str | Path,
    workers: int = 2,
    ray_address: str | None = None,
    progress: bool = True,
    overrides: Sequence[str] = (),
    on_result: Callable[[dict[str, Any]], None] | None = None,
    train: bool = True,
) -> SweepSummary:
    """Run every unfinished run of ``sweep`` into ``results_dir``; resumable.

    Args:
        sweep: a :class:`SweepSpec` or the path of a sweep YAML file.
        results_dir: one folder per run is made in it, plus ``sweep.yaml`` (the resolved sweep).
        workers: runs at once. Local: processes (``spawn``, 1 torch thread each); ``0`` runs
            them one after the other in this process (debugging, tests). With Ray: tasks in
            flight at once.
        ray_address: a Ray cluster address (``"auto"``, ``"ray://host:10001"``; ``"local"``
            starts one here). Needs ``pip install ray``.
        progress: show a tqdm bar of runs done / running / left.
        overrides: ``key=value`` overrides (as in :func:`sweep_from_dict`) when ``sweep`` is a path.
        on_result: called in this process with each run's outcome dict.
        train: ``False`` runs nothing: it only checks the finished runs against the sweep and
            records the sweep (``sweep.yaml``, with the protocol file's hash of today), as
            before publishing runs made by an earlier sweep.

    Returns:
        a :class:`SweepSummary`; failed runs are listed with their error (their folders hold
        ``error.json``) and are retried, from their last checkpoint, by the next call.
    """
    spec = sweep if isinstance(sweep, SweepSpec) else load_sweep(sweep, overrides)
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    runs = plan_runs(spec, results_dir)
    lock = _lock(results_dir)
    try:
        summary = SweepSummary(results_dir=results_dir, runs=[r.name for r in runs])
        pending = []
        for r in runs:
            result = Path(r.run_dir) / RESULT_FILE
            if result.is_file():
                check_same_config(r, json.loads(result.read_text())["config"], "result.json")
                summary.skipped.append(r.name)
            elif train:
                pending.append(r)
        tmp = results_dir / ".sweep.yaml.tmp"  # only once every finished run is this sweep's
        tmp.write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False))
        os.replace(tmp, results_dir / "sweep.yaml")
        bar = _Progress(len(runs), len(summary.skipped), progress)
        try:
            if ray_address and pending:  # Ray only when there is something to train
                _run_ray(pending, ray_address, workers, bar, summary, on_result)
            elif workers <= 0:
                _run_inline(pending, bar, summary, on_result)
            else:
                _run_local(pending, workers, bar, summary, on_result)
        finally:
            bar.close()
    finally:
        lock.unlink(missing_ok=True)
    return summary


def _done(summary, bar, on_result, spec: RunSpec, out=None, err=None) -> None:
    if err is None:
        _record(summary, out)
        bar.finish(True)
        if on_result is not None:
            on_result(out)
    else:
        summary.failed[spec.name] = f"{type(err).__name__}: {err}"
        bar.finish(False)
        print(f"run {spec.name} failed: {type(err).__name__}: {err}", file=sys.stderr)


def _run_inline(pending: Iterable[RunSpec], bar, summary, on_result) -> None:
    for spec in pending:
        bar.start()
        try:
            out = execute_run(spec)
        except (KeyboardInterrupt, SweepError):
            raise
        except Exception as err:  # noqa: BLE001 - reported, the sweep goes on
            _done(summary, bar, on_result, spec, err=err)
        else:
            _done(summary, bar, on_result, spec, out)


def _run_local(pending: list[RunSpec], workers: int, bar, summary, on_result) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(pending)
    ctx = multiprocessing.get_context("spawn")
    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker)
        in_flight: dict[Any, RunSpec] = {}
        broken = False
        try:
            while queue or in_flight:
                while queue and len(in_flight) < workers and not broken:
                    spec = queue.pop(0)
                    in_flight[pool.submit(_in_worker, execute_run, spec)] = spec
                    bar.start()
                if not in_flight:
                    break
                finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in finished:
                    spec = in_flight.pop(fut)
                    try:
                        out = fut.result()
                    except BrokenProcessPool as err:  # a worker died (killed, out of memory)
                        broken = True
                        _done(summary, bar, on_result, spec, err=err)
                    except SweepError:
                        raise
                    except Exception as err:  # noqa: BLE001
                        _done(summary, bar, on_result, spec, err=err)
                    else:
                        _done(summary, bar, on_result, spec, out)
                if broken and not in_flight:
                    break  # a fresh pool for what is left
        except BaseException:  # Ctrl-C, SweepError: cancelling a future does not stop its run
            running = list((getattr(pool, "_processes", None) or {}).values())  # private
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in running:
                proc.terminate()  # SIGTERM: a run in training writes a checkpoint, then stops
            deadline = time.monotonic() + STOP_GRACE_S
            for proc in running:
                proc.join(max(0.0, deadline - time.monotonic()))
                if proc.is_alive():
                    proc.kill()
            raise
        pool.shutdown(wait=True)


def _run_ray(pending: list[RunSpec], address: str, workers: int, bar, summary, on_result) -> None:
    try:
        import ray
    except ImportError as err:
        raise SweepError(
            f"--ray-address {address!r} needs Ray, which is not installed: "
            "pip install 'ray>=2.9' (an optional dependency; local runs need nothing more)"
        ) from err
    started_here = not ray.is_initialized()
    if started_here:
        if address == "local":
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        # a dead worker (killed, out of memory) is retried; an exception in the run is not
        remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(_ray_execute)
        queue = list(pending)
        limit = workers if workers > 0 else len(queue)
        in_flight: dict[Any, RunSpec] = {}
        while queue or in_flight:
            while queue and len(in_flight) < limit:
                spec = queue.pop(0)
                in_flight[remote.remote(spec)] = spec
                bar.start()
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in ready:
                spec = in_flight.pop(ref)
                try:
                    out = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - RayTaskError wraps the cause
                    _done(summary, bar, on_result, spec, err=err)
                else:
                    _done(summary, bar, on_result, spec, out)
    finally:
        if started_here:
            ray.shutdown()
