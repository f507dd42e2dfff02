"""The sweep on a local Ray instance (127.0.0.1, no dashboard, no usage stats): two workers, a
worker killed mid-run whose run Ray retries from its last checkpoint, and results equal to a
local sweep's (in this process: the same ``execute_run`` at one torch thread). One Ray instance for the module (its start is the slow part)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from torchrl_gdq.bench.run import WORKER_FILE
from torchrl_gdq.bench.sweep import load_sweep, run_sweep

ray = pytest.importorskip("ray", reason="the 'ray' extra: pip install -e '.[ray]'")

ROOT = Path(__file__).resolve().parents[1]
# the tiny protocol's runs, GDQ only, twice as long: a worker can be killed after a checkpoint
OVERRIDES = ["axes.algo=[gdq]", "total_frames=512", "evaluation.steps=50"]


@pytest.fixture(scope="module")
def local_ray():
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_USAGE_STATS_ENABLED", "0")
        ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
                 log_to_driver=False, configure_logging=False)  # fmt: skip
        yield
        ray.shutdown()


def _kill_after_first_checkpoint(run: Path, killed: list[int], timeout_s: float = 120) -> None:
    """SIGKILL the process that runs ``run`` once its first checkpoint is written."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (run / "latest").is_file() and (run / WORKER_FILE).is_file():
            pid = int((run / WORKER_FILE).read_text().strip().rsplit(":", 1)[1])
            if pid != os.getpid():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.05)


def test_two_workers_a_killed_worker_resumes_and_results_equal_local(local_ray, tmp_path):
    sweep = load_sweep(ROOT / "benchmarks" / "protocols" / "tiny.yaml", OVERRIDES)
    killed: list[int] = []
    killer = threading.Thread(
        target=_kill_after_first_checkpoint, args=(tmp_path / "ray" / "gdq-n2-s1", killed)
    )
    killer.start()
    on_ray = run_sweep(sweep, tmp_path / "ray", workers=2, ray_address="auto", progress=False)
    killer.join()
    assert killed, "the run finished before its worker could be killed"
    assert on_ray.ok, on_ray.failed
    # the killed run was retried by Ray and continued from its checkpoint, not restarted
    resumed = json.loads((tmp_path / "ray" / "gdq-n2-s1" / "result.json").read_text())
    assert resumed["status"] == "resumed" and resumed["resumed_from"] >= 128
    assert not (tmp_path / "ray" / "gdq-n2-s1" / WORKER_FILE).exists()

    local = run_sweep(sweep, tmp_path / "local", workers=0, progress=False)  # in this process
    assert local.ok and set(local.started) == {"gdq-n2-s0", "gdq-n2-s1"}
    for name in ("gdq-n2-s0", "gdq-n2-s1"):
        a = json.loads((tmp_path / "ray" / name / "result.json").read_text())
        b = json.loads((tmp_path / "local" / name / "result.json").read_text())
        assert (a["frames"], a["updates"]) == (b["frames"], b["updates"]) == (512, a["updates"])
        assert repr(a["train"]) == repr(b["train"]) and repr(a["eval"]) == repr(b["eval"]), name
