"""End to end: a tiny training run of every algorithm, resume equivalence, NaN stop, the CLI."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys

import pytest
import torch
from conftest import wait_until

from torchrl_gdq.cli import main as cli_main
from torchrl_gdq.train import NonFiniteLossError, Trainer, TrainingInterrupted, load_config
from torchrl_gdq.train.checkpoint import CheckpointError
from torchrl_gdq.train.trainer import _StopRequests

ALGOS = ["gdq", "iql", "vdn", "qmix"]

TINY = [
    "env.num_envs=4",
    "frames_per_batch=64",
    "total_frames=512",
    "replay.warmup_frames=128",
    "replay.batch_size=32",
    "replay.capacity=4096",
    "optim.updates_per_batch=2",
    "algo.n_step=3",  # the buffer arithmetic below
    "logging.progress=false",
    "logging.interval_frames=128",
    "logging.backends=[csv]",
    "eval.interval_frames=0",
    "eval.num_envs=2",
    "eval.steps=60",
    "eval.gif=false",
    "checkpoint.interval_frames=256",
    "model.num_cells=[32]",
    "model.stream_cells=16",
]
NAV = ["env=navigation", "env.n_robots=2", "env.horizon=200"]
COOP = ["env=coop_nav", "env.n_robots=3", "model.activation=tanh"]


def _cfg(*extra: str):
    return load_config(overrides=[*TINY, *extra])


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("task", ["navigation", "coop_vmas", "coop_mpe2"])
def test_tiny_run_every_algorithm(tmp_path, algo, task):
    extra = {"navigation": NAV, "coop_vmas": COOP, "coop_mpe2": [*COOP, "env.backend=pettingzoo"]}
    cfg = _cfg(*extra[task], f"algo={algo}")
    trainer = Trainer(cfg, tmp_path)
    before = [p.detach().clone() for p in trainer.qnet.parameters()]
    out = trainer.train()
    assert out["frames"] == 512
    # 8 batches of 4 envs x 16 steps; 3-step windows hold back 2 steps per env, so the buffer
    # holds 56, 120, 184, ... transitions: updates (2 per batch) start at the 3rd batch
    assert len(trainer.buffer) == 512 - 4 * 2
    assert trainer.updates == 2 * 6
    # training changed the robots' weights, and the policy the collector runs is the same network
    after = list(trainer.qnet.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
    collected_by = list(trainer.collector.policy.parameters())
    assert all(p is q for p, q in zip(collected_by, after, strict=True))
    for name in ("config.yaml", "metrics.csv", "eval.csv", "learning_curve.png", "latest"):
        assert (tmp_path / name).exists(), name
    assert all(math.isfinite(v) for k, v in trainer.history[-1].items() if k.startswith("loss/"))


@pytest.mark.parametrize("core", ["stack", "lstm"])
def test_tiny_run_windowed_cores(tmp_path, core):
    """The cores that read a window train end to end on ``("agents", "observation_history")``,
    which the replay stores at ``s`` and ``s'``."""
    trainer = Trainer(_cfg(*NAV, "algo=gdq", f"model.core={core}", "env.history=3"), tmp_path)
    assert trainer.qnet.in_keys == [("agents", "observation_history")]
    before = [p.detach().clone() for p in trainer.qnet.parameters()]
    trainer.train()
    sample = trainer.buffer[:4]
    assert sample["agents", "observation_history"].shape == (4, 2, 3, 35)
    assert sample["next", "agents", "observation_history"].shape == (4, 2, 3, 35)
    after = list(trainer.qnet.parameters())
    assert all(not torch.equal(a, b) for a, b in zip(after, before, strict=True))


@pytest.mark.parametrize("algo", ["gdq", "qmix"])
def test_tiny_run_flat_actions(tmp_path, algo):
    """``env.flat_actions``: one head of 25 joint actions (D = 1, K = 25) end to end."""
    trainer = Trainer(_cfg(*NAV, f"algo={algo}", "env.flat_actions=true"), tmp_path)
    net = trainer.qnet.module
    assert (net.action_branches, net.action_choices) == (1, 25)
    trainer.train()
    action = trainer.buffer[:8]["agents", "action"]
    assert action.shape == (8, 2, 1) and int(action.max()) < 25
    assert all(math.isfinite(v) for k, v in trainer.history[-1].items() if k.startswith("loss/"))


@pytest.mark.parametrize(
    "algo, switches",
    [("gdq", []), ("gdq_paper", ["algo.gdq.output=joint"]), ("iql", [])],
)
def test_tiny_run_without_target_networks(tmp_path, algo, switches):
    """No target copy at all (``algo.agent_target=false``: GDQ's estimator has none either): no updater,
    and training still moves every network."""
    trainer = Trainer(_cfg(*NAV, f"algo={algo}", "algo.agent_target=false", *switches), tmp_path)
    assert trainer.target_updater is None
    before = [p.detach().clone() for p in trainer.loss_module.parameters()]
    trainer.train()
    after = list(trainer.loss_module.parameters())
    assert all(not torch.equal(a, b) for a, b in zip(after, before, strict=True))


def _weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in trainer.loss_module.state_dict().items()}


def test_resume_is_bit_exact(tmp_path):
    """A run killed after its checkpoint at 256 frames and resumed ends exactly as one that ran
    straight through: same weights (online and target), metrics and priorities."""
    cfg = _cfg(*NAV, "algo=gdq", "checkpoint.interval_frames=256")
    straight = Trainer(cfg, tmp_path / "straight")
    straight.train()

    killed = tmp_path / "killed"
    killed.mkdir()
    import shutil

    shutil.copytree(tmp_path / "straight" / "ckpt-0000000256", killed / "ckpt-0000000256")
    (killed / "latest").write_text("ckpt-0000000256\n")
    resumed = Trainer.resume(killed)
    assert resumed.frames == 256
    resumed.train()

    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    drop = {"time_s", "fps"}  # wall-clock

    def rows(trainer):  # NaN (no epoch ended yet) compares equal to NaN
        return [{k: repr(v) for k, v in r.items() if k not in drop} for r in trainer.history]

    assert len(straight.history) == 4 and rows(straight) == rows(resumed)
    sample_a = straight.buffer.sampler._sum_tree.query(0, len(straight.buffer))
    sample_b = resumed.buffer.sampler._sum_tree.query(0, len(resumed.buffer))
    assert sample_a == sample_b


def test_stop_requests_first_signal_asks_a_second_ctrl_c_stops_at_once():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with _StopRequests() as stop:
        assert stop.signum is None
        os.kill(os.getpid(), signal.SIGTERM)
        assert wait_until(lambda: stop.signum is not None, 5)
        assert stop.signum == signal.SIGTERM
        os.kill(os.getpid(), signal.SIGTERM)  # ignored: the stop is under way
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            wait_until(lambda: False, 2)
        assert stop.signum == signal.SIGTERM
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_ctrl_c_mid_batch_checkpoints_and_the_resumed_run_is_bit_exact(tmp_path, monkeypatch):
    """Ctrl-C while the 5th batch is being collected: the batch is finished (its updates
    included), a checkpoint at 320 frames is written, and the resumed run ends exactly as one
    that ran straight through."""
    cfg = _cfg(*NAV, "algo=gdq")
    straight = Trainer(cfg, tmp_path / "straight")
    straight.train()

    stopped = Trainer(cfg, tmp_path / "stopped")
    add = stopped.metrics.add

    def add_then_interrupt(batch):
        add(batch)
        if stopped.frames == 320:
            os.kill(os.getpid(), signal.SIGINT)
            wait_until(lambda: False, 0.05)  # the handler has run

    monkeypatch.setattr(stopped.metrics, "add", add_then_interrupt)
    with pytest.raises(TrainingInterrupted) as stop:
        stopped.train()
    assert stop.value.signum == signal.SIGINT and stop.value.frames == 320
    assert stop.value.checkpoint == tmp_path / "stopped" / "ckpt-0000000320"
    assert "torchrl-gdq resume" in str(stop.value)
    assert stopped.updates == 2 * 3 and stopped.final_eval is None  # batches 3, 4 and 5
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler

    resumed = Trainer.resume(tmp_path / "stopped")
    assert resumed.frames == 320
    resumed.train()
    a, b = _weights(straight), _weights(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a), "the resumed run drifted"
    rows = [{k: repr(v) for k, v in r.items() if k not in ("time_s", "fps")} for r in
            resumed.history]  # fmt: skip
    assert rows == [{k: repr(v) for k, v in r.items() if k not in ("time_s", "fps")}
                    for r in straight.history]  # fmt: skip


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_cli_sigterm_to_the_process_group_leaves_a_checkpoint(tmp_path):
    """``kill -TERM -<pgid>`` reaches the learner and its collector process at once: the
    command still writes a checkpoint of the batch boundary it stopped at, exits with 143
    and names the command that continues."""
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "torchrl_gdq.cli", "train", *TINY, *NAV, "collector_processes=1",
           "total_frames=10000000", "checkpoint.interval_frames=0", f"logging.run_dir={tmp_path}",
           "logging.run_name=run"]  # fmt: skip
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    try:
        wait_until(lambda: (run / "metrics.csv").is_file() or proc.poll() is not None, 120)
        assert proc.poll() is None, proc.stderr.read()
        os.killpg(proc.pid, signal.SIGTERM)
        err = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM at frame" in err and f"torchrl-gdq resume {run}" in err
    frames = int(err.split("stopped by SIGTERM at frame ")[1].split(":")[0])
    resumed = Trainer.resume(run)
    try:
        assert resumed.frames == frames >= 128 and resumed.final_eval is None
    finally:
        resumed.close()


def test_gdq_without_its_estimator_share_trains_exactly_as_iql(tmp_path):
    """GDQ at w = 0 bootstraps on V_i' alone, IQL's target. The estimator's weights come from a
    forked RNG, so the two runs of one seed draw the same exploration and replay: the robots'
    weights, TD errors and priorities end identical. At w = 1 they differ from the first update
    that moves the estimator, so what separates GDQ from IQL is only V_G,i' - V_i'."""

    def robots(*extra):
        trainer = Trainer(_cfg(*NAV, "algo.branch_loss=mean", *extra), tmp_path / str(len(extra)))
        trainer.train()
        tree = trainer.buffer.sampler._sum_tree.query(0, len(trainer.buffer))
        return list(trainer.loss_module.agent_network_params.values(True, True)), tree

    iql, iql_tree = robots("algo=iql")
    gdq0, gdq0_tree = robots("algo=gdq", "algo.gdq.global_value_weight=0")
    gdq1, _ = robots("algo=gdq", "algo.gdq.global_value_weight=1", "algo.gdq.fit=state")
    assert all(torch.equal(a, b) for a, b in zip(iql, gdq0, strict=True))
    assert iql_tree == gdq0_tree
    assert not all(torch.equal(a, b) for a, b in zip(iql, gdq1, strict=True))


def test_nonfinite_loss_stops_with_a_checkpoint(tmp_path, monkeypatch):
    cfg = _cfg(*COOP, "algo=gdq")
    trainer = Trainer(cfg, tmp_path)
    original = trainer.loss_module.forward
    calls = {"n": 0}

    def poisoned(td):
        out = original(td)
        calls["n"] += 1
        if calls["n"] == 3:
            out["loss"] = out["loss"] * float("nan")
        return out

    monkeypatch.setattr(trainer.loss_module, "forward", poisoned)
    with pytest.raises(NonFiniteLossError, match="nan at update 2"):
        trainer.train()
    assert (tmp_path / "ckpt-before-nonfinite" / "state.pt").is_file()
    again = Trainer.resume(tmp_path)
    assert again.updates == 2


def test_cli_train_eval_resume_and_errors(tmp_path, capsys):
    args = ["train", *TINY, *NAV, f"logging.run_dir={tmp_path}", "logging.run_name=cli"]
    assert cli_main(args) == 0
    run = tmp_path / "cli"
    assert (run / "latest").is_file()
    assert cli_main(["eval", str(run), "--map", "test", "--steps", "40", "--num-envs", "1",
                     "--json", str(tmp_path / "eval.json")]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "| test |" in printed and (tmp_path / "eval.json").is_file()
    # bad input: the message names the key or the file, exit code 2, nothing written
    assert cli_main(["train", "algo.n_step=0", f"logging.run_dir={tmp_path}"]) == 2
    assert "algo.n_step=0" in capsys.readouterr().err
    assert cli_main(["eval", str(tmp_path / "missing")]) == 2
    assert "no state.pt" in capsys.readouterr().err
    assert cli_main(["train", "env.map=nowhere", f"logging.run_dir={tmp_path}"]) == 2
    assert "nowhere" in capsys.readouterr().err
    assert not any(p.name.startswith("gdq-navigation") for p in tmp_path.iterdir())  # no run folder
    with pytest.raises(SystemExit):
        cli_main(["train", "--no-such-flag"])
    with pytest.raises(CheckpointError):
        Trainer.resume(tmp_path / "missing")


def test_collector_process_trains(tmp_path):
    """With ``collector_processes=1`` the envs run in a second process and still learn from the
    learner's current weights (shared memory)."""
    cfg = _cfg(*NAV, "algo=iql", "collector_processes=1")
    trainer = Trainer(cfg, tmp_path)
    before = [p.detach().clone() for p in trainer.qnet.parameters()]
    out = trainer.train()
    assert out["frames"] >= 512 and trainer.updates > 0
    assert any(
        not torch.equal(a, b) for a, b in zip(trainer.qnet.parameters(), before, strict=True)
    )
    assert (tmp_path / "latest").is_file()
    # a resume starts new episodes: no n-step window may join steps of the old ones to them
    assert trainer.nstep._pending is not None
    resumed = Trainer.resume(tmp_path)
    assert resumed.nstep._pending is None and resumed.frames == trainer.frames
    assert len(resumed.buffer) == len(trainer.buffer)
    resumed.close()


def test_old_checkpoints_are_pruned(tmp_path):
    cfg = _cfg(*COOP, "algo=iql", "checkpoint.interval_frames=128", "checkpoint.keep_last=2")
    Trainer(cfg, tmp_path).train()
    kept = sorted(p.name for p in tmp_path.glob("ckpt-*"))
    assert kept == ["ckpt-0000000384", "ckpt-0000000512"]  # saved every 128 frames
    assert (tmp_path / "latest").read_text().strip() == "ckpt-0000000512"


@pytest.mark.parametrize("backend", ["vmas", "pettingzoo"])
def test_evaluate_checkpoint_on_coop_nav(tmp_path, backend):
    """A saved coop_nav run evaluates greedily (mpe2's spec-only env was closed unstarted)."""
    from torchrl_gdq.train import builders, evaluate_checkpoint
    from torchrl_gdq.train.checkpoint import save_checkpoint
    from torchrl_gdq.train.config import config_to_dict

    cfg = load_config(overrides=["env=coop_nav", f"env.backend={backend}", "eval.num_envs=1"])
    env = builders.make_env(cfg, train=False)
    loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    env.close(raise_if_closed=False)
    state = {"format": 1, "config": config_to_dict(cfg), "loss_module": loss.state_dict()}
    save_checkpoint(tmp_path, "ckpt-0000000000", state)
    out = evaluate_checkpoint(tmp_path, steps=50, num_envs=2)
    assert out["episodes"] == 4  # 2 envs x 50 steps of 25-step episodes
    assert out["collision_percentage"] >= 0 and out["landmark_distance"] > 0


@pytest.mark.parametrize(
    "schedule,expected", [("constant", 1.0), ("linear", 0.55), ("cosine", 0.55)]
)
def test_lr_schedule_follows_the_time_budget(tmp_path, schedule, expected):
    """A run ended by its time budget decays its learning rate over that budget (with
    ``total_frames`` far away, an update-count schedule would stay at the start)."""
    cfg = _cfg(*NAV, f"optim.lr_schedule={schedule}", "time_budget_s=100", "total_frames=10000000")
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.frames, trainer.train_time = 1000, 50.0  # half of the time, 0.01 % of the frames
    trainer.scheduler.step()
    lr = trainer.optimizer.param_groups[0]["lr"]
    assert lr == pytest.approx(cfg.optim.lr * expected)
    trainer.train_time = 100.0
    trainer.scheduler.step()
    end = 1.0 if schedule == "constant" else cfg.optim.lr_end_factor
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(cfg.optim.lr * end)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("algo", ["gdq", "qmix"])
def test_whole_loop_on_cuda(tmp_path, algo):
    """``device=cuda``: the env, the replay storage, the networks and the losses live on the GPU,
    the loop trains, and the run resumes there."""
    cfg = _cfg(*NAV, f"algo={algo}", "device=cuda", "checkpoint.interval_frames=256")
    trainer = Trainer(cfg, tmp_path)
    out = trainer.train()
    assert out["frames"] == 512 and trainer.updates == 2 * 6
    assert all(p.device.type == "cuda" for p in trainer.loss_module.parameters())
    assert trainer.buffer[:4]["agents", "observation"].device.type == "cuda"
    assert math.isfinite(trainer.history[-1]["loss/loss"])
    resumed = Trainer.resume(tmp_path)
    assert resumed.frames == 512 and next(resumed.qnet.parameters()).device.type == "cuda"
    resumed.close()


def test_same_training_names_what_differs():
    """``benchmarks/same_training.py``'s comparison: identical runs give nothing; a changed
    tensor, update count or logged value is named."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "same_training.py"
    spec = importlib.util.spec_from_file_location("same_training", path)
    same = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(same)
    run = {"state": {"w": torch.ones(3), "b": torch.zeros(1)}, "updates": 8,
           "rows": [{"frames": 128.0, "train/success": math.nan}]}  # fmt: skip
    twin = {"state": {k: v.clone() for k, v in run["state"].items()}, "updates": 8,
            "rows": [{"frames": 128.0, "train/success": math.nan}]}  # fmt: skip
    assert same.compare(run, twin) == []
    twin["state"]["w"][1] += 1e-7
    twin["updates"] = 9
    twin["rows"][0]["frames"] = 129.0
    diffs = same.compare(run, twin)
    assert any(d.startswith("w: max |difference|") for d in diffs)
    assert "updates: 8 and 9" in diffs and any("logged rows" in d for d in diffs)
    assert not any(d.startswith("b:") for d in diffs)
