"""Run folders that cannot run code, lose data or collide: the attacks and faults, reproduced.

One tiny run (``benchmarks/kill_during_save.py``'s: 512 frames, a checkpoint every 128) is
trained once; each test works on a copy of it: ``base`` (its checkpoint at 384 frames, with
its replay buffer) or ``full`` (the finished run).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import pickle
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import kill_during_save as kds  # noqa: E402

from torchrl_gdq.cli import main as cli_main  # noqa: E402
from torchrl_gdq.train import Trainer, builders, load_config  # noqa: E402
from torchrl_gdq.train.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from torchrl_gdq.train.replay_state import read_replay, restore_replay, save_replay  # noqa: E402
from torchrl_gdq.train.run_folder import RunFolder, RunFolderError  # noqa: E402

SLOW = bool(os.environ.get("RUN_SLOW"))
CKPT = "ckpt-0000000384"
FILES = ["state.pt", "buffer/storage.pt", "buffer/sampler.pt", "buffer/writer.pt"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    trainer, base = kds.prepare(root)
    return {"root": root, "base": base, "full": root / "full", "trainer": trainer}


@pytest.fixture
def run(runs, tmp_path):
    """A copy of the run at its checkpoint of 384 frames."""
    shutil.copytree(runs["base"], tmp_path / "run")
    return tmp_path / "run"


def _digests(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _reseal(ckpt: Path) -> None:
    """Rewrite the manifest to match the files, as an attacker who edits a checkpoint would."""
    manifest = json.loads((ckpt / "MANIFEST.json").read_text())
    files = [p.relative_to(ckpt).as_posix() for p in ckpt.rglob("*") if p.is_file()]
    manifest["files"] = {
        rel: {"size": (ckpt / rel).stat().st_size, "sha256": _digests(ckpt)[rel]}
        for rel in files
        if rel != "MANIFEST.json"
    }
    (ckpt / "MANIFEST.json").write_text(json.dumps(manifest))


def _resume_fails(run: Path, capsys, *fragments: str) -> str:
    """``torchrl-gdq resume run`` exits 2 with one line naming every fragment."""
    assert cli_main(["resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in err, err
    return err


class _Loud:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


class _Quiet:
    def __reduce__(self):
        return (os.getcwd, ())


# ------------------------------------------------------------------------ 1. no code execution
@pytest.mark.parametrize("quiet", [False, True], ids=["loud", "quiet"])
@pytest.mark.parametrize(
    "name", [*FILES, "MANIFEST.json", "latest", "config.yaml"], ids=lambda n: n.split("/")[-1]
)
def test_no_file_of_a_run_folder_runs_code(run, tmp_path, capsys, name, quiet):
    """Each file of a run folder replaced by a pickle whose ``__reduce__`` writes a marker file
    (and the manifest rewritten to match): resume refuses it, and the marker never appears; a
    quiet payload (no side effect) is refused the same way, never a silent exit 0."""
    marker = tmp_path / "pwned"
    payload = _Quiet() if quiet else _Loud(marker)
    ckpt = run / CKPT
    if name.endswith(".pt"):
        torch.save({"rows": payload}, ckpt / name)
        _reseal(ckpt)
    elif name == "MANIFEST.json":
        (ckpt / name).write_bytes(pickle.dumps(payload))
    elif name == "config.yaml":
        cmd = "os.getcwd" if quiet else "os.system"
        args = "[]" if quiet else f'["touch {marker}"]'
        (run / name).write_text(f"!!python/object/apply:{cmd} {args}\n")
    else:
        (run / name).write_bytes(pickle.dumps(payload))
    _resume_fails(run, capsys, name.split("/")[-1] if name != "latest" else "latest")
    assert not marker.exists()


# ----------------------------------------------------------------- 2. no silent data corruption
@pytest.mark.parametrize("resealed", [False, True], ids=["as-is", "manifest-rewritten"])
def test_a_truncated_buffer_is_refused_and_the_checkpoint_left_as_it_was(run, capsys, resealed):
    storage = run / CKPT / "buffer" / "storage.pt"
    storage.write_bytes(storage.read_bytes()[:1000])
    if resealed:
        _reseal(run / CKPT)
    before = _digests(run)
    _resume_fails(run, capsys, "buffer/storage.pt", "truncated or corrupted")
    assert _digests(run) == before  # loading wrote nothing


def test_a_missing_an_extra_or_an_altered_file_is_named(run, capsys):
    ckpt = run / CKPT
    (ckpt / "buffer" / "sampler.pt").rename(run / "sampler.pt")
    _resume_fails(run, capsys, "buffer/sampler.pt is missing")
    (run / "sampler.pt").rename(ckpt / "buffer" / "sampler.pt")
    (ckpt / "notes.txt").write_text("extra")
    _resume_fails(run, capsys, "notes.txt is not in MANIFEST.json")
    (ckpt / "notes.txt").unlink()
    shutil.move(ckpt / "buffer", run / "buffer")  # the whole buffer, of a run still to train
    _resume_fails(run, capsys, "its replay buffer (buffer/, listed in MANIFEST.json) was removed")
    shutil.move(run / "buffer", ckpt / "buffer")
    data = bytearray((ckpt / "state.pt").read_bytes())
    data[-100] ^= 1
    (ckpt / "state.pt").write_bytes(bytes(data))
    _resume_fails(run, capsys, "state.pt is corrupted or altered")


def test_a_state_without_a_key_is_named(run, capsys):
    state = torch.load(run / CKPT / "state.pt", weights_only=True)
    del state["config"]
    torch.save(state, run / CKPT / "state.pt")
    _reseal(run / CKPT)
    _resume_fails(run, capsys, "has no ['config']")
    assert cli_main(["eval", str(run), "--steps", "10"]) == 2
    assert "has no ['config']" in capsys.readouterr().err
    from torchrl_gdq.train import evaluate_checkpoint  # from Python: the same named error

    with pytest.raises(CheckpointError, match=r"has no \['config'\]"):
        evaluate_checkpoint(run, steps=10)


def test_a_checkpoint_holds_only_the_filled_rows_of_the_buffer(runs):
    ckpt = runs["base"] / CKPT
    saved = read_replay(ckpt / "buffer")
    rows = saved["rows"]
    n = rows.shape[0]
    row_bytes = sum(t.numel() * t.element_size() for t in rows.values(True, True)) / n
    capacity = load_config(overrides=kds.TINY).replay.capacity
    size = (ckpt / "buffer" / "storage.pt").stat().st_size
    assert 0 < n < capacity / 4
    assert size < 1.1 * n * row_bytes + 65536  # the rows, not the 4096 allocated ones
    assert runs["trainer"].buffer._storage._storage.shape[0] == capacity


def test_the_restored_buffer_samples_exactly_as_the_saved_one(tmp_path):
    cfg = load_config(overrides=["replay.capacity=64", "replay.batch_size=8"])
    g_original, g_restored = torch.Generator().manual_seed(0), torch.Generator()
    original = builders.make_replay(cfg, g_original)
    original.extend(TensorDict({"x": torch.arange(40.0), "td_error": torch.rand(40)}, [40]))
    sample = original.sample()
    sample["td_error"] = torch.rand(8) * 5
    original.update_tensordict_priority(sample)
    save_replay(original, tmp_path / "buffer")
    restored = builders.make_replay(cfg, g_restored)
    restore_replay(restored, read_replay(tmp_path / "buffer"))
    g_restored.set_state(g_original.get_state())
    a, b = original.sample(), restored.sample()
    assert torch.equal(a["x"], b["x"]) and torch.equal(a["priority_weight"], b["priority_weight"])
    assert original._writer._cursor == restored._writer._cursor == 40
    assert original.sampler._max_priority[0] == restored.sampler._max_priority[0]
    assert len(restored) == 40 and torch.equal(restored[:40]["x"], torch.arange(40.0))


# ---------------------------------------------------------------- 3. exclusive run folders
def test_a_second_writer_is_refused(run, capsys):
    holder = RunFolder.claim(run, new=False)
    before = _digests(run)
    try:
        with pytest.raises(RunFolderError, match=f"in use by pid {os.getpid()} on host"):
            Trainer.resume(run)
        assert _digests(run) == before  # nothing was written
    finally:
        holder.release()
    assert not (run / "LOCK").exists()


def test_training_into_a_folder_that_holds_a_run_is_refused(run, capsys):
    args = ["train", *kds.TINY, f"logging.run_dir={run.parent}", f"logging.run_name={run.name}"]
    before = _digests(run)
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and f"torchrl-gdq resume {run}" in err
    assert _digests(run) == before


def test_a_stale_lock_is_taken_over_and_a_foreign_one_is_not(tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    lock = {"pid": dead.pid, "host": socket.gethostname(), "token": "x", "since": "then"}
    (tmp_path / "LOCK").write_text(json.dumps(lock))
    with pytest.warns(UserWarning, match=f"took over the lock of pid {dead.pid}"):
        RunFolder.claim(tmp_path, new=True).release()
    (tmp_path / "LOCK").write_text(json.dumps({**lock, "host": "elsewhere"}))
    with pytest.raises(RunFolderError, match="in use by pid .* on host elsewhere"):
        RunFolder.claim(tmp_path, new=True)


def test_a_file_system_without_hard_links_still_locks(tmp_path, monkeypatch):
    def no_links(*args):
        raise OSError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    first = RunFolder.claim(tmp_path, new=True)
    with pytest.raises(RunFolderError, match=f"in use by pid {os.getpid()}"):
        RunFolder.claim(tmp_path, new=True)
    first.release()
    RunFolder.claim(tmp_path, new=True).release()


def test_default_run_names_do_not_collide():
    from torchrl_gdq.train.run_folder import default_run_name

    cfg = load_config()
    assert len({default_run_name(cfg) for _ in range(50)}) == 50


def test_a_read_only_run_folder_is_a_named_error(run, capsys, monkeypatch):
    run.chmod(0o555)
    try:
        if os.geteuid() == 0:  # root writes anyway: give the lock the error a user would get
            monkeypatch.setattr(Path, "write_text", _permission_denied)
        _resume_fails(run, capsys, f"run folder {run} is not writable")
    finally:
        run.chmod(0o755)


def _permission_denied(*args, **kwargs):
    raise PermissionError(13, "Permission denied")


# -------------------------------------------------------------------- 6. resume as saved
def test_resume_refuses_an_edited_config_file(run, capsys):
    text = (run / "config.yaml").read_text()
    (run / "config.yaml").write_text(text.replace("gamma: 0.99", "gamma: 7.5"))
    _resume_fails(run, capsys, "config.yaml was edited and is no longer valid: algo.gamma=7.5")
    (run / "config.yaml").write_text(text.replace("gamma: 0.99", "gamma: 0.9"))
    _resume_fails(run, capsys, "algo.gamma is 0.9 there, 0.99 in the checkpoint")


def test_a_finished_run_resumes_as_finished(runs, tmp_path):
    full = tmp_path / "full"
    shutil.copytree(runs["full"], full)
    shutil.rmtree(full / "ckpt-0000000512" / "buffer")  # as a finished sweep removes it
    before = {p.name: p.stat().st_mtime_ns for p in full.iterdir()}
    resumed = Trainer.resume(full)
    out = resumed.train()
    assert out["frames"] == 512 and resumed.frames == 512 and out["eval"] == resumed.final_eval
    after = {p.name: p.stat().st_mtime_ns for p in full.iterdir()}
    assert after == before  # no batch, no checkpoint, no pruning, nothing rewritten


# ------------------------------------------------------------- 10. no duplicate log rows
def test_kill_and_resume_leave_no_duplicate_log_rows(runs, run):
    """The killed run's logger had written rows up to 512 frames; resumed at 384 it must not
    write the rows of 448 and 512 a second time."""
    full = runs["full"]
    shutil.copytree(full / "torchrl_csv", run / "torchrl_csv", dirs_exist_ok=True)
    resumed = Trainer.resume(run)
    resumed.train()
    files = sorted((full / "torchrl_csv" / "scalars").rglob("*.csv"))
    assert files
    for path in files:
        rel = path.relative_to(full)
        lines = (run / rel).read_text().splitlines()
        steps = [line.split(",")[0] for line in lines]
        assert len(steps) == len(set(steps)), rel
        assert steps == [line.split(",")[0] for line in path.read_text().splitlines()], rel
    assert (run / "metrics.csv").read_text().count("\n") == (
        full / "metrics.csv"
    ).read_text().count("\n")


# -------------------------------------------------------------------- 4. crash-safe saves
def test_a_kill_at_any_step_of_a_save_leaves_a_resumable_run(runs, tmp_path):
    """A save (a periodic one, and one under the name ``latest`` holds) killed before each of
    its file-system steps, or halfway through writing a file: ``latest`` names a complete
    checkpoint each time, and every ``ckpt-*`` folder left is complete. CI kills at one step in
    three and resumes one killed run; ``RUN_SLOW=1`` kills at every step and resumes them all
    (``benchmarks/kill_during_save.py`` prints that matrix)."""
    rows = kds.matrix(
        runs["trainer"], runs["base"], tmp_path, resume_every=1 if SLOW else 0,
        step_every=1 if SLOW else 3,
    )  # fmt: skip
    assert all(r["resumable"] for r in rows), [r for r in rows if not r["resumable"]]
    assert sum(r["killed"] for r in rows) >= len(rows) - 2 and any(r["torn"] for r in rows)
    assert {r["latest"] for r in rows} == {CKPT, "ckpt-0000000512", f"{CKPT}.1"}
    # a run killed after its new checkpoint was renamed into place, before `latest` moved
    killed = tmp_path / "killed"
    shutil.copytree(runs["base"], killed)
    trainer = runs["trainer"]
    trainer.run_dir = killed
    steps, _ = kds.count_steps(lambda: trainer.save(CKPT))
    for k in range(steps, 0, -1):  # the last step before `latest` names the new checkpoint
        shutil.rmtree(killed)
        shutil.copytree(runs["base"], killed)
        assert kds.kill_at(lambda: trainer.save(CKPT), k) == kds.KILLED
        if (killed / "latest").read_text().strip() == CKPT:
            break
    assert (killed / f"{CKPT}.1").is_dir() and (killed / CKPT).is_dir()
    assert kds.kill_at(lambda: trainer.save("ckpt-0000000999"), 5) == kds.KILLED
    assert (killed / ".ckpt-0000000999.tmp").is_dir()  # a save killed while writing
    resumed = Trainer.resume(killed)
    assert resumed.train()["frames"] == 512
    assert not [p.name for p in killed.glob(".*") if p.is_dir()]  # the killed save's left-overs
    state, _ = load_checkpoint(killed)
    assert state["counters"]["frames"] == 512
    with pytest.raises(CheckpointError):
        load_checkpoint(killed / ".nothing")
