"""Benchmarks: rliable statistics on hand-checked arrays, the report of a fixture results folder,
sweep planning, resume of an interrupted sweep, a tiny local sweep end to end, contribution
folders: their check, their merge, and the committed ones remade from their data."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import needs_rliable, rliable_missing, wait_until

from torchrl_gdq.bench.sweep import (
    SweepError,
    load_sweep,
    plan_runs,
    run_name,
    run_sweep,
    sweep_from_dict,
)
from torchrl_gdq.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ROOT / "benchmarks" / "protocols"


TINY = {
    "env.name": "navigation",
    "env.num_envs": 2,
    "env.horizon": 200,
    "frames_per_batch": 32,
    "total_frames": 256,
    "replay.warmup_frames": 64,
    "replay.batch_size": 32,
    "replay.capacity": 4096,
    "logging.interval_frames": 64,
    "eval.steps": 40,
    "eval.num_envs": 1,
    "eval.interval_frames": 0,
    "eval.gif": False,
    "model.num_cells": [32],
    "checkpoint.interval_frames": 128,
}


def _tiny_sweep(algos=("gdq", "qmix"), seeds=(0, 1), **extra):
    return sweep_from_dict(
        {
            "name": "tiny-test",
            "base": TINY,
            "axes": {"algo": list(algos), "n_robots": [2], "seed": list(seeds)},
            "evaluation": {"maps": ["test"], "steps": 150, "num_envs": 2, "seed": 12345},
            **extra,
        }
    )


# --------------------------------------------------------------------------- statistics
@needs_rliable
def test_iqm_is_the_mean_of_the_middle_half():
    from torchrl_gdq.bench import stats

    assert stats.iqm(np.arange(1, 9)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert stats.iqm([10, 1, 2, 3, 4, 5, 6, 7, 8, -50]) == pytest.approx(4.5)  # outliers cut
    # [runs, tasks]: the IQM is over every score of every task
    assert stats.iqm(np.arange(1, 9).reshape(4, 2)) == pytest.approx(4.5)


@needs_rliable
def test_bootstrapped_statistics_are_rliables_to_the_bit():
    """The IQM and the probability of improvement inside the bootstrap equal rliable's
    ``aggregate_iqm`` and ``probability_of_improvement`` exactly, ties included."""
    from rliable import metrics

    from torchrl_gdq.bench import stats

    rng = np.random.default_rng(0)
    for trial in range(300):
        runs_x, runs_y, tasks = rng.integers(1, 8), rng.integers(1, 8), rng.integers(1, 4)
        # few distinct values: many ties; or continuous scores
        if trial % 2:
            draw = lambda *shape: rng.integers(0, 4, shape).astype(float)  # noqa: E731
        else:
            draw = lambda *shape: rng.normal(size=shape)  # noqa: E731
        x, y = draw(runs_x, tasks), draw(runs_y, tasks)
        assert stats._iqm(x) == metrics.aggregate_iqm(x)
        assert stats._poi(x, y) == metrics.probability_of_improvement(x, y)
        assert stats._poi(x, x) == metrics.probability_of_improvement(x, x) == 0.5
    y[0, 0] = np.nan
    assert math.isnan(stats._poi(x, y)) and math.isnan(metrics.probability_of_improvement(x, y))


@needs_rliable
def test_mean_std_by_hand():
    from torchrl_gdq.bench import stats

    mean, std, n = stats.mean_std([1.0, 2.0, 3.0, float("nan")])
    assert (mean, std, n) == (2.0, 1.0, 3)  # sample std, NaN dropped
    assert math.isnan(stats.mean_std([5.0])[1])


@needs_rliable
def test_bootstrap_ci_contains_the_iqm_and_is_reproducible():
    from torchrl_gdq.bench import stats

    scores = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0])
    point, lo, hi = stats.iqm_with_ci(scores, reps=300, seed=3)
    assert point == pytest.approx(5.5)
    assert 1.0 <= lo < point < hi <= 10.0
    assert stats.iqm_with_ci(scores, reps=300, seed=3) == (point, lo, hi)
    # constant scores: a degenerate interval at the value
    assert stats.iqm_with_ci(np.full(6, 2.5), reps=100) == pytest.approx((2.5, 2.5, 2.5))
    # several tasks: one stratified bootstrap, per task and over all
    by_task = stats.iqm_by_task({"n2": np.arange(1, 9), "n4": np.arange(11, 19)}, reps=200)
    assert by_task["n2"][0] == pytest.approx(4.5) and by_task["n4"][0] == pytest.approx(14.5)
    assert by_task["all"][0] == pytest.approx(
        stats.iqm(np.stack([np.arange(1, 9), np.arange(11, 19)], 1))
    )
    for point, lo, hi in by_task.values():
        assert lo <= point <= hi


@needs_rliable
def test_probability_of_improvement_by_hand():
    from torchrl_gdq.bench import stats

    separated = stats.probability_of_improvement([5.0, 6.0, 7.0], [1.0, 2.0, 3.0], reps=200)
    assert separated == pytest.approx((1.0, 1.0, 1.0))
    assert stats.probability_of_improvement([1.0, 2.0, 3.0], [5.0, 6.0, 7.0], reps=200)[0] == 0.0
    assert stats.probability_of_improvement([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], reps=200)[0] == 0.5
    # 5 of the 6 pairs (x, y) have x > y
    p, lo, hi = stats.probability_of_improvement([2.0, 3.0, 4.0], [1.0, 2.5], reps=300)
    assert p == pytest.approx(5 / 6) and lo <= p <= hi
    # ties count one half: x = [1, 3], y = [2, 3] -> (0 + 0 + 1 + 0.5) / 4
    assert stats.probability_of_improvement([1.0, 3.0], [2.0, 3.0], reps=50)[0] == 0.375
    pois = stats.poi_by_task({"a": [5, 6, 7], "b": [1, 2, 3]}, {"a": [1, 2, 3], "b": [1, 2, 3]},
                             reps=100, overall=True)  # fmt: skip
    assert pois["a"][0] == 1.0 and pois["b"][0] == 0.5 and pois["all"][0] == 0.75


# --------------------------------------------------------------------------- report
PAPER_LIKE = {  # (algo, N) -> per-seed (reward, steps, collision %, success %)
    ("gdq", 4): [(29.0, 240.0, 0.5, 95.0), (30.0, 242.0, 0.8, 96.0), (31.0, 244.0, 1.1, 97.0)],
    ("qmix", 4): [(25.0, 290.0, 1.0, 85.0), (26.0, 295.0, 1.5, 86.0), (27.0, 300.0, 2.0, 87.0)],
    ("gdq", 8): [(23.0, 280.0, 16.0, 80.0), (24.0, 285.0, 17.0, 81.0), (25.0, 290.0, 18.0, 82.0)],
    ("qmix", 8): [(17.0, 355.0, 33.0, 60.0), (18.0, 360.0, 34.0, 61.0), (19.0, 365.0, 35.0, 62.0)],
}


@needs_rliable
def test_mean_difference_by_hand():
    from torchrl_gdq.bench import stats

    d, lo, hi = stats.mean_difference([80.0, 82.0, 84.0], [70.0, 72.0], reps=300)
    assert d == 11.0
    assert 8.0 <= lo < d < hi <= 14.0  # resampled means stay within the extreme runs
    assert stats.mean_difference([1.0, 1.0], [1.0, 1.0], reps=50) == (0.0, 0.0, 0.0)


@needs_rliable
def test_paired_difference_resamples_the_pairs():
    from torchrl_gdq.bench import stats

    x, y = [80.0, 90.0, 70.0, 85.0], [79.0, 88.0, 69.0, 84.0]  # differences 1, 2, 1, 1
    d, lo, hi = stats.paired_difference(x, y, reps=300)
    assert d == pytest.approx(1.25)
    assert 1.0 <= lo < d < hi <= 2.0  # within the pairs' differences
    assert stats.mean_difference(x, y, reps=300)[1] < 0.0  # the seeds' spread hides it there
    with pytest.raises(ValueError, match=r"one shape, got \(4, 1\) and \(3, 1\)"):
        stats.paired_difference(x, y[:3])


def _write_fixture(root: Path, short_run: str = "qmix-n8-s2") -> Path:
    """A results folder as a sweep leaves it: result.json + metrics.csv per run."""
    for (algo, n), seeds in PAPER_LIKE.items():
        for seed, (reward, steps, coll, succ) in enumerate(seeds):
            name = run_name(algo, n, seed)
            run = root / name
            run.mkdir(parents=True)
            last = 1000 if name == short_run else 1200
            frames = list(range(200, last + 1, 200))
            with (run / "metrics.csv").open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["frames", "time_s", "train/epochs", "train/success",
                            "train/collision", "train/reward", "train/steps"])  # fmt: skip
                for i, fr in enumerate(frames):
                    s = "nan" if i == 0 else f"{succ * i / len(frames):.3f}"
                    w.writerow([fr, i, 10 * i, s, 100 - float(s) if i else "nan", reward, steps])
            result = {
                "format": 1, "name": name, "env": "navigation", "algo": algo, "n_robots": n,
                "seed": seed, "map": "train", "frames": last, "updates": 10,
                "train_time_s": 60.0 + seed, "wall_time_s": 70.0 + seed, "epochs_per_robot": 50 / n,
                "train": {"success": succ - 5, "collision": coll + 2, "reward": reward - 1,
                          "steps": steps, "epochs": 50.0},
                "eval": {"test": {"success": succ, "collision": coll, "timeout": 100 - succ - coll,
                                  "reward": reward, "steps": steps, "epochs": 40.0}},
                "evaluation": {"maps": ["test"], "steps": 1000, "num_envs": 8, "seed": 12345},
                "status": "started", "machine": {"host": "fixture-host", "cpu": "Test CPU",
                                                 "cores": 2},
                "config": {"total_frames": last, "time_budget_s": 0.0},
            }  # fmt: skip
            (run / "result.json").write_text(json.dumps(result))
    (root / "unfinished-run").mkdir()  # no result.json: not in the report
    (root / "unfinished-run" / "metrics.csv").write_text("frames\n1\n")
    return root


@needs_rliable
def test_report_from_a_fixture_results_folder(tmp_path):
    from torchrl_gdq.bench.report import write_report

    results = _write_fixture(tmp_path / "results")
    files = write_report(results, reps=200, command="torchrl-gdq report fixture")
    out = results / "report"
    for name in ("marl_eval.json", "results.csv", "summary.csv", "poi.csv", "report.md",
                 "learning_curves.png", "iqm.png"):  # fmt: skip
        assert files[name] == out / name and (out / name).is_file(), name
    for png in ("learning_curves.png", "iqm.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, png

    # marl-eval JSON: env -> task -> algo -> seed_k -> step_k / absolute_metrics
    data = json.loads((out / "marl_eval.json").read_text())
    assert list(data) == ["navigation"]
    assert set(data["navigation"]) == {"n4", "n8"}
    assert set(data["navigation"]["n4"]) == {"gdq", "qmix"}
    seeds = data["navigation"]["n8"]["qmix"]
    assert set(seeds) == {"seed_0", "seed_1", "seed_2"}
    run = data["navigation"]["n4"]["gdq"]["seed_1"]
    assert run["absolute_metrics"]["return"] == [30.0]
    assert run["absolute_metrics"]["steps"] == [242.0]
    assert run["absolute_metrics"]["collision"] == [0.8]
    assert run["step_1"]["step_count"] == 400 and run["step_1"]["success"] == [pytest.approx(16.0)]
    # every run of a task has the same steps: the grid of the shortest run (qmix-n8-s2, 5 rows)
    for algo in ("gdq", "qmix"):
        for seed_run in data["navigation"]["n8"][algo].values():
            steps = [k for k in seed_run if k.startswith("step_")]
            assert len(steps) == 5 and seed_run["step_4"]["step_count"] == 1000
            assert set(seed_run["step_0"]) == {"step_count", "return", "success", "collision",
                                               "steps"}  # fmt: skip
    assert len([k for k in data["navigation"]["n4"]["gdq"]["seed_0"] if k.startswith("step_")]) == 6

    # Table I layout: our mean ± std beside the paper's
    md = (out / "report.md").read_text()
    assert "torchrl-gdq report fixture" in md and "Test CPU" in md
    # 12 runs: training 4 x (60 + 61 + 62) s, wall time 4 x (70 + 71 + 72) s
    assert "- Measured cost: 12 runs, 732 s (0.2 h) of training and 852 s (0.2 h) of wall" in md
    assert (
        "| GDQ | 4 | 30.0 ± 1.0 | 30.1 ± 2.7 | 242 ± 2 | 242 ± 18 | 0.8 ± 0.3 | 0.8 ± 1.8 |" in md
    )
    assert (
        "| QMIX | 8 | 18.0 ± 1.0 | 18.2 ± 3.9 | 360 ± 5 | 361 ± 29 | 34.0 ± 1.0 | 34.2 ± 4.1 |"
        in md
    )
    assert "unfinished-run" not in md
    assert "![learning_curves](learning_curves.png)" in md

    # summary: IQM of 3 seeds (rliable trims none of 3) with a CI around it
    summary = list(csv.DictReader((out / "summary.csv").open()))
    row = next(r for r in summary if (r["algo"], r["task"], r["metric"]) == ("gdq", "n4", "reward"))
    assert float(row["iqm"]) == pytest.approx(30.0) and float(row["mean"]) == pytest.approx(30.0)
    assert float(row["iqm_ci_low"]) <= 30.0 <= float(row["iqm_ci_high"])
    assert any(r["task"] == "all" for r in summary)
    # GDQ beats QMIX on every seed pair (higher reward, fewer steps and collisions) -> P = 1,
    # except collisions at N = 4: GDQ's 1.1 % is above QMIX's 1.0 % -> 8 of 9 pairs
    poi = list(csv.DictReader((out / "poi.csv").open()))
    assert {(r["other"], r["task"], r["metric"]) for r in poi} == {
        ("qmix", t, m) for t in ("n4", "n8") for m in ("reward", "steps", "collision")
    }
    p = {(r["task"], r["metric"]): float(r["probability"]) for r in poi}
    assert p.pop(("n4", "collision")) == pytest.approx(8 / 9)
    assert set(p.values()) == {1.0}
    assert {r["better_is"] for r in poi if r["metric"] == "collision"} == {"lower"}


@needs_rliable
def test_cli_report(tmp_path, capsys):
    results = _write_fixture(tmp_path / "results")
    assert cli_main(["report", str(results), "--reps", "100", "--out", str(tmp_path / "r"),
                     "--x", "epochs"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "| GDQ | 8 | 24.0 ± 1.0 | 24.3 ± 2.8 |" in printed
    assert (tmp_path / "r" / "report.md").is_file()
    assert cli_main(["report", str(tmp_path / "empty")]) == 2
    assert "no finished run" in capsys.readouterr().err


@needs_rliable
def test_report_sets_the_papers_gdq_beside_both_gdq_estimators(tmp_path, capsys):
    results = _write_fixture(tmp_path / "results")
    for run in sorted(results.glob("gdq-n8-s*")):  # the same runs, as if made by gdq_paper
        twin = results / run.name.replace("gdq-", "gdq_paper-")
        twin.mkdir()
        (twin / "metrics.csv").write_text((run / "metrics.csv").read_text())
        result = json.loads((run / "result.json").read_text())
        (twin / "result.json").write_text(json.dumps({**result, "algo": "gdq_paper",
                                                      "name": twin.name}))  # fmt: skip
    assert cli_main(["report", str(results), "--reps", "50", "--out", str(tmp_path / "r")]) == 0
    printed = capsys.readouterr().out
    assert "| GDQ | 8 | 24.0 ± 1.0 | 24.3 ± 2.8 |" in printed
    assert "| GDQ-paper | 8 | 24.0 ± 1.0 | 24.3 ± 2.8 |" in printed
    assert "| QMIX | 8 |" in printed and "| GDQ-paper | 4 |" not in printed


# --------------------------------------------------------------------------- sweep files
def test_protocol_hash_covers_what_runs_not_its_prose(tmp_path):
    from torchrl_gdq.bench.protocol import protocol_sha256

    text = (PROTOCOLS / "tiny.yaml").read_text()
    data = yaml.safe_load(text)
    first = tmp_path / "a.yaml"
    first.write_text(text)
    same = tmp_path / "b.yaml"  # reordered, uncommented, its cost measured and restated
    restated = {**dict(reversed(data.items())), "cost": "78 s", "description": "other words"}
    same.write_text(yaml.safe_dump(restated))
    other = tmp_path / "c.yaml"  # one more env step per run is another protocol
    other.write_text(yaml.safe_dump({**data, "base": {**data["base"], "total_frames": 257}}))
    assert protocol_sha256(first) == protocol_sha256(same) != protocol_sha256(other)
    assert load_sweep(same).protocol_sha256 == protocol_sha256(first)


def test_sweeps_name_their_protocol_inside_its_repository(tmp_path, monkeypatch):
    """A protocol of another clone (a frozen checkout) is named as in every clone."""
    clone = tmp_path / "clone"
    (clone / ".git").mkdir(parents=True)
    (clone / "benchmarks").mkdir()
    shutil.copy2(PROTOCOLS / "tiny.yaml", clone / "benchmarks" / "tiny.yaml")
    monkeypatch.chdir(tmp_path)
    assert load_sweep(clone / "benchmarks" / "tiny.yaml").protocol_file == "benchmarks/tiny.yaml"
    assert load_sweep(PROTOCOLS / "tiny.yaml").protocol_file == "benchmarks/protocols/tiny.yaml"


def test_protocols_plan_the_paper_runs():
    defaults = load_sweep(PROTOCOLS / "paper_defaults.yaml")
    full = load_sweep(PROTOCOLS / "paper_full.yaml")
    d, f = plan_runs(defaults, "r"), plan_runs(full, "r")
    assert len(d) == 5 * 3 * 5 and {r.algo for r in d} == {"gdq", "gdq_paper", "qmix", "vdn", "iql"}
    assert len(f) == 4 * 3 * 10 and {r.algo for r in f} == {"gdq", "qmix", "vdn", "iql"}
    assert {r.n_robots for r in f} == {2, 4, 8} and {r.seed for r in f} == set(range(10))
    assert defaults.cost and full.cost  # each states what it costs
    # a frame budget per robot count, so that runs of any machine pool into one table
    budget = {r.n_robots: r.config["total_frames"] for r in d}
    assert budget == {2: 300_000, 4: 400_000, 8: 600_000} and defaults.machines == "pooled"
    assert not any(r.config.get("time_budget_s") for r in d)
    # every run evaluates on the unseen map with the same goal sequence
    assert {(r.evaluation.maps, r.evaluation.seed) for r in f} == {(("test",), 12345)}
    assert f[0].name == "gdq-n2-s0" and Path(f[0].run_dir) == Path("r") / "gdq-n2-s0"


def test_sweep_file_errors_name_the_problem():
    with pytest.raises(SweepError, match="run gdq-n2-s0: algo.n_step=0"):
        sweep_from_dict({"base": {**TINY, "algo.n_step": 0}, "axes": {"n_robots": [2]},
                         "evaluation": {"steps": 10}})  # fmt: skip
    with pytest.raises(SweepError, match="unknown axes"):
        sweep_from_dict({"axes": {"lr": [1]}})
    with pytest.raises(SweepError, match="which an axis sets"):
        sweep_from_dict({"base": {"seed": 3}})
    with pytest.raises(SweepError, match="not in axes.n_robots"):
        sweep_from_dict({"axes": {"n_robots": [2]}, "per_value": {"n_robots": {8: {}}}})
    with pytest.raises(SweepError, match="does not exist"):
        load_sweep("no/such/file.yaml")
    # overrides: axes, evaluation, and config keys for every run
    s = load_sweep(PROTOCOLS / "paper_defaults.yaml", ["axes.seed=[7]", "evaluation.steps=99",
                                                     "optim.lr=0.001"])  # fmt: skip
    assert s.axes["seed"] == [7] and s.evaluation.steps == 99 and s.base["optim.lr"] == 0.001
    assert s.overrides == ["axes.seed=[7]", "evaluation.steps=99", "optim.lr=0.001"]
    # overrides that set what the file says leave the protocol as it is: none recorded
    same = load_sweep(PROTOCOLS / "paper_defaults.yaml", ["axes.seed=[0,1,2,3,4]",
                                                        "evaluation.steps=1000"])  # fmt: skip
    assert same.overrides == [] and same.axes == load_sweep(PROTOCOLS / "paper_defaults.yaml").axes
    assert run_name("gdq", 4, 1, "maps/corridor.json") == "gdq-n4-s1-corridor"


def test_ray_address_without_ray_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    with pytest.raises(SweepError, match="needs Ray, which is not installed"):
        run_sweep(_tiny_sweep(algos=("gdq",), seeds=(0,)), tmp_path, ray_address="auto",
                  progress=False)  # fmt: skip


# --------------------------------------------------------------------------- sweeps that run
def test_interrupted_sweep_resumes_and_skips(tmp_path, monkeypatch):
    """A finished run is skipped (its result.json untouched), a run killed after a checkpoint
    is continued from it (not restarted) and ends exactly as it would have."""
    sweep = _tiny_sweep(algos=("gdq",), seeds=(0, 1), keep_checkpoints="all",
                        keep_final_buffer=True)  # fmt: skip
    first = run_sweep(sweep, tmp_path, workers=0, progress=False)
    assert first.ok and first.started == ["gdq-n2-s0", "gdq-n2-s1"]
    done, killed = tmp_path / "gdq-n2-s0", tmp_path / "gdq-n2-s1"
    mtime = (done / "result.json").stat().st_mtime_ns
    before = json.loads((killed / "result.json").read_text())
    # kill gdq-n2-s1 after its checkpoint at 128 frames: no result, no later checkpoint
    (killed / "result.json").unlink()
    shutil.rmtree(killed / "ckpt-0000000256")
    (killed / "latest").write_text("ckpt-0000000128\n")

    from torchrl_gdq.train import Trainer

    calls = {"init": 0}
    init = Trainer.__init__

    def counting(self, *a, **k):
        calls["init"] += 1
        init(self, *a, **k)

    monkeypatch.setattr(Trainer, "__init__", counting)
    import torchrl_gdq.bench.run as run_module

    read_state, reads = run_module._read_state, []

    def earlier_attempt_of_1000s(run_dir):  # the checkpoint continued from says 1000 s more
        state = read_state(run_dir)
        if not reads and state is not None:
            state["counters"]["train_time"] += 1000.0
        reads.append(state)
        return state

    monkeypatch.setattr(run_module, "_read_state", earlier_attempt_of_1000s)
    second = run_sweep(sweep, tmp_path, workers=0, progress=False)
    earlier = reads[0]["counters"]["train_time"]
    assert second.skipped == ["gdq-n2-s0"] and second.resumed == ["gdq-n2-s1"]
    assert second.started == [] and calls["init"] == 1  # one Trainer: the resumed one
    assert (done / "result.json").stat().st_mtime_ns == mtime
    after = json.loads((killed / "result.json").read_text())
    assert after["status"] == "resumed" and after["resumed_from"] == 128
    assert after["wall_time_s"] > earlier > 1000.0  # the earlier attempt's training counts
    assert after["frames"] == before["frames"] == 256 and after["updates"] == before["updates"]
    # bit-exact resume: the same training metrics and the same unseen-map evaluation
    assert repr(after["train"]) == repr(before["train"])
    assert repr(after["eval"]) == repr(before["eval"])
    # a third call has nothing to do; a changed config is refused, not mixed in
    third = run_sweep(sweep, tmp_path, workers=0, progress=False)
    assert third.skipped == ["gdq-n2-s0", "gdq-n2-s1"]
    # train=False runs nothing, and records the sweep anew (as before publishing)
    (killed / "result.json").unlink()
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump({"name": "an older record"}))
    record = run_sweep(sweep, tmp_path, workers=0, progress=False, train=False)
    assert record.skipped == ["gdq-n2-s0"] and not record.resumed and not record.started
    assert not (killed / "result.json").exists()
    assert yaml.safe_load((tmp_path / "sweep.yaml").read_text()) == sweep.to_dict()
    other = _tiny_sweep(algos=("gdq",), seeds=(0, 1), base={**TINY, "optim.lr": 0.01})
    with pytest.raises(SweepError, match="optim"):
        run_sweep(other, tmp_path, workers=0, progress=False)


def test_run_killed_before_its_first_checkpoint_starts_afresh(tmp_path):
    sweep = _tiny_sweep(algos=("iql",), seeds=(0,))
    run = tmp_path / "iql-n2-s0"
    run.mkdir()
    (run / "config.yaml").write_text("stale: true\n")
    (run / "metrics.csv").write_text("frames\n32\n")
    summary = run_sweep(sweep, tmp_path, workers=0, progress=False)
    assert summary.started == ["iql-n2-s0"]
    result = json.loads((run / "result.json").read_text())
    assert result["frames"] == 256 and "stale" not in (run / "config.yaml").read_text()
    # keep_checkpoints=last, keep_final_buffer=false: one checkpoint, without its buffer
    assert [p.name for p in run.glob("ckpt-*")] == ["ckpt-0000000256"]
    assert not (run / "ckpt-0000000256" / "buffer").exists()
    from torchrl_gdq.train import evaluate_checkpoint

    assert evaluate_checkpoint(run, steps=20, num_envs=1)["epochs"] >= 0  # still loads


def test_tiny_local_sweep_end_to_end(tmp_path):
    """2 algorithms x 2 seeds in 2 spawned worker processes, then the report."""
    seen = []
    summary = run_sweep(_tiny_sweep(), tmp_path, workers=2, progress=False, on_result=seen.append)
    assert summary.ok, summary.failed
    names = {"gdq-n2-s0", "qmix-n2-s0", "gdq-n2-s1", "qmix-n2-s1"}
    assert set(summary.started) == names and {o["name"] for o in seen} == names
    for name in names:
        result = json.loads((tmp_path / name / "result.json").read_text())
        assert result["frames"] == 256 and result["algo"] == name.split("-")[0]
        assert result["config"]["seed"] == int(name[-1]) and result["config"]["threads"] == 1
        assert result["evaluation"]["seed"] == 12345 and "test" in result["eval"]
        assert (tmp_path / name / "metrics.csv").is_file()
    # the same eval seed gives the same goals: evaluating one checkpoint twice agrees exactly
    from torchrl_gdq.train import evaluate_checkpoint

    again = evaluate_checkpoint(tmp_path / "gdq-n2-s0", map="test", steps=150, num_envs=2,
                                seed=12345)  # fmt: skip
    stored = json.loads((tmp_path / "gdq-n2-s0" / "result.json").read_text())["eval"]["test"]
    assert repr({k: float(v) for k, v in again.items()}) == repr(stored)
    if rliable_missing() is None:
        from torchrl_gdq.bench.report import write_report

        files = write_report(tmp_path, reps=100)
        data = json.loads(files["marl_eval.json"].read_text())
        assert set(data["navigation"]["n2"]) == {"gdq", "qmix"}
        assert "| GDQ | 2 |" in files["report.md"].read_text()


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie that nobody reaped counts as gone)."""
    try:
        os.kill(pid, 0)
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except ProcessLookupError:
        return False
    except OSError:  # it went meanwhile, or there is no /proc to tell a zombie by
        return not Path("/proc").is_dir()
    return state != "Z"


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_a_killed_sweeps_workers_stop_and_a_training_one_leaves_a_checkpoint(tmp_path):
    """The sweep is SIGKILLed while one worker sleeps and the other trains a run that writes no
    interval checkpoint: both exit soon after (neither trains on), and the run has a
    checkpoint the next sweep continues from."""
    script = tmp_path / "pool.py"
    script.write_text(
        "import multiprocessing, os, sys, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from torchrl_gdq.bench.sweep import _in_worker, _init_worker\n"
        "def train(run_dir, overrides):\n"
        "    from torchrl_gdq.train import Trainer, load_config\n"
        "    Trainer(load_config(overrides=overrides), run_dir).train()\n"
        "if __name__ == '__main__':\n"
        "    ctx = multiprocessing.get_context('spawn')\n"
        "    pool = ProcessPoolExecutor(2, mp_context=ctx, initializer=_init_worker)\n"
        "    asleep = pool.submit(_in_worker, time.sleep, 120)\n"
        "    training = pool.submit(_in_worker, train, sys.argv[1], sys.argv[2:])\n"
        "    print(*{p.pid for p in pool._processes.values()}, flush=True)\n"
        "    time.sleep(600)\n"
    )
    run = tmp_path / "run"
    overrides = ["env.n_robots=2", "env.num_envs=4", "frames_per_batch=64",
                 "total_frames=10000000", "checkpoint.interval_frames=0", "logging.progress=false",
                 "logging.interval_frames=128", "logging.backends=[csv]", "model.num_cells=[32]",
                 "replay.warmup_frames=128", "replay.batch_size=32"]  # fmt: skip
    sweep = subprocess.Popen([sys.executable, str(script), str(run), *overrides],
                             stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        workers = [int(pid) for pid in sweep.stdout.readline().split()]
        assert len(workers) == 2 and all(_alive(w) for w in workers)
        assert wait_until(lambda: (run / "metrics.csv").is_file(), 120), "the run did not start"
        assert not (run / "latest").exists()
        sweep.send_signal(signal.SIGKILL)
        sweep.wait(10)
        assert wait_until(lambda: not any(_alive(w) for w in workers), 30), "a worker trains on"
    finally:
        sweep.kill()
        sweep.stdout.close()
    from torchrl_gdq.train import Trainer

    resumed = Trainer.resume(run)
    try:
        assert resumed.frames >= 128 and resumed.final_eval is None
    finally:
        resumed.close()


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_stops_a_sweep_with_a_checkpoint_per_run_in_training(tmp_path):
    """Ctrl-C (SIGINT to the sweep's process group) while a run trains: the sweep exits 130
    with one line once its worker has written the run's checkpoint, and leaves no process."""
    protocol = yaml.safe_load((ROOT / "benchmarks" / "protocols" / "tiny.yaml").read_text())
    protocol["base"].update({"total_frames": 10_000_000, "checkpoint.interval_frames": 0})
    protocol["axes"] = {"algo": ["gdq"], "n_robots": [2], "seed": [0]}
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(protocol))
    run = tmp_path / "res" / "gdq-n2-s0"
    cmd = [sys.executable, "-m", "torchrl_gdq.cli", "bench", str(tmp_path / "p.yaml"),
           "--results", str(tmp_path / "res"), "--workers", "1", "--no-progress"]  # fmt: skip
    sweep = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, start_new_session=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    try:
        assert wait_until(lambda: (run / "metrics.csv").is_file(), 120), "the run did not start"
        os.killpg(sweep.pid, signal.SIGINT)
        err = sweep.communicate(timeout=60)[1]
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
    assert sweep.returncode == 130, err
    assert "sweep stopped; runs in training were given 120 s to write a checkpoint" in err

    def group_alive() -> bool:
        try:
            os.killpg(sweep.pid, 0)
        except ProcessLookupError:
            return False
        return True

    assert wait_until(lambda: not group_alive(), 15), "a process of the sweep outlived it"
    from torchrl_gdq.train import Trainer

    resumed = Trainer.resume(run)
    try:
        assert resumed.frames > 0 and resumed.final_eval is None
    finally:
        resumed.close()


@needs_rliable
def test_reproduce_script_dry_run_and_publish(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "benchmarks" / "reproduce.py")
    reproduce = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reproduce)
    assert reproduce.main(["defaults", "--dry-run", "--results", str(tmp_path / "none")]) == 0
    assert "75 runs" in capsys.readouterr().out
    results = _write_fixture(tmp_path / "results")
    (results / "sweep.yaml").write_text(yaml.safe_dump(
        {"name": "fixture", "axes": {"algo": ["gdq", "qmix"], "n_robots": [4, 8],
                                     "seed": [0, 1, 2]}}))  # fmt: skip
    argv = ["full", "--results", str(results), "--report-only", "--reps", "50",
            "--publish", str(tmp_path / "published"), "--machine", "box"]  # fmt: skip
    # publishing records the protocol as its file says: runs of another config are refused
    assert reproduce.main(argv) == 2
    assert "its result.json was made with another config" in capsys.readouterr().err
    assert not (tmp_path / "published").exists()
    assert yaml.safe_load((results / "sweep.yaml").read_text())["name"] == "fixture"
    from torchrl_gdq.bench.publish import publish_and_check

    assert publish_and_check(results, tmp_path / "published", "box", reps=50) == 1  # see below
    dest = tmp_path / "published" / "fixture-box"
    for name in ("report.md", "marl_eval.json", "results.csv", "manifest.json", "sweep.yaml",
                 "gdq-n4-s0/result.json", "gdq-n4-s0/metrics.csv", "learning_curves.png"):  # fmt: skip
        assert (dest / name).is_file(), name
    assert not list(dest.glob("**/ckpt-*")) and not (dest / "unfinished-run").exists()
    manifest = json.loads((dest / "manifest.json").read_text())
    assert manifest["seeds"] == [0, 1, 2] and manifest["cost"]["runs"] == 12
    assert manifest["cost"]["train_time_s"] == pytest.approx(4 * (60 + 61 + 62))
    # the fixture records no commit and no protocol file: both named
    err = capsys.readouterr().err
    assert "not a git commit" in err and "protocol file '' not found" in err
    assert "[fixture-box](fixture-box/report.md)" in (dest.parent / "index.md").read_text()


def test_dry_run_says_where_each_run_stands(tmp_path, capsys):
    results = tmp_path / "results"
    (results / "gdq-n8-s0").mkdir(parents=True)
    (results / "gdq-n8-s0" / "result.json").write_text("{}")
    (results / "iql-n2-s9").mkdir()
    (results / "iql-n2-s9" / "latest").write_text("ckpt-0000001000")
    assert cli_main(["bench", str(PROTOCOLS / "paper_full.yaml"), "--dry-run",
                     "--results", str(results)]) == 0  # fmt: skip
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("120 runs into " + str(results)
                             + ": 1 finished, 1 to continue, 118 to start")  # fmt: skip
    assert "  gdq-n8-s0 (finished)" in lines and "  iql-n2-s9 (continues)" in lines
    assert "  qmix-n4-s3" in lines


def test_cli_bench_dry_run_and_errors(tmp_path, capsys):
    assert cli_main(["bench", str(PROTOCOLS / "paper_full.yaml"), "--dry-run",
                     "--results", str(tmp_path)]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "120 runs" in out and "iql-n8-s9" in out and "cost:" in out
    assert cli_main(["bench", str(PROTOCOLS / "tiny.yaml"), "algo.n_step=0", "--dry-run"]) == 2
    assert "algo.n_step=0" in capsys.readouterr().err


# --------------------------------------------------------------------------- contributions
RESULTS = ROOT / "docs" / "results"
PUBLISHED = sorted(p.parent for p in RESULTS.glob("*/manifest.json"))


def _same_csv(a: Path, b: Path) -> None:
    """Equal CSV files, numbers within 1e-9 (the last digits of a bootstrap may differ)."""
    ra, rb = list(csv.reader(a.open())), list(csv.reader(b.open()))
    assert len(ra) == len(rb) and ra[0] == rb[0], a.name
    for row_a, row_b in zip(ra[1:], rb[1:], strict=True):
        for x, y in zip(row_a, row_b, strict=True):
            try:
                fx, fy = float(x), float(y)
            except ValueError:
                assert x == y, (a.name, x, y)
            else:
                assert fx == pytest.approx(fy, rel=1e-9, abs=1e-9, nan_ok=True), (a.name, x, y)


def test_docs_results_hold_contributions():
    assert PUBLISHED, "docs/results holds no contribution folder (no */manifest.json)"
    assert not [p for p in RESULTS.iterdir() if p.is_dir() and p not in PUBLISHED]


@needs_rliable
@pytest.mark.parametrize("folder", PUBLISHED, ids=lambda p: p.name)
def test_published_tables_are_what_their_data_give(folder, tmp_path):
    """Every committed report is remade from the folder's data alone and must be equal."""
    from torchrl_gdq.bench.contribution import check_contribution
    from torchrl_gdq.bench.report import write_report

    assert check_contribution(folder) == []
    files = write_report(folder, out_dir=tmp_path)
    for name in ("report.md", "marl_eval.json"):
        assert files[name].read_text() == (folder / name).read_text(), (
            f"{folder.name}/{name} is not what its data give: run `torchrl-gdq report "
            f"docs/results/{folder.name}` and commit the result"
        )
    for name in ("results.csv", "summary.csv", "poi.csv"):
        _same_csv(files[name], folder / name)
    assert {p.name for p in files.values()} <= {p.name for p in folder.iterdir()}


def test_published_index_is_generated(tmp_path):
    from torchrl_gdq.bench.contribution import write_index

    for folder in PUBLISHED:
        (tmp_path / folder.name).mkdir()
        for name in ("manifest.json", "sweep.yaml"):
            shutil.copy2(folder / name, tmp_path / folder.name / name)
    assert write_index(tmp_path).read_text() == (RESULTS / "index.md").read_text()


@pytest.fixture
def tiny_copy(tmp_path):
    """A copy of the committed tiny-protocol contribution, to break."""
    (src,) = [p for p in PUBLISHED if p.name.startswith("tiny-")]
    return Path(shutil.copytree(src, tmp_path / src.name))


def _edit_json(path: Path, **changes) -> None:
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}, indent=2))


def test_check_names_what_is_missing_or_dirty(tiny_copy, capsys):
    from torchrl_gdq.bench.contribution import check_contribution

    assert check_contribution(tiny_copy) == []
    manifest = json.loads((tiny_copy / "manifest.json").read_text())
    _edit_json(tiny_copy / "manifest.json", commit=manifest["commit"] + "+dirty",
               protocol_sha256="0" * 64, overrides=["total_frames=64"])  # fmt: skip
    (tiny_copy / "gdq-n2-s1" / "result.json").unlink()
    (tiny_copy / "qmix-n2-s0" / "metrics.csv").unlink()
    (tiny_copy / "summary.csv").unlink()
    (tiny_copy / "qmix-n2-s1" / "ckpt-0000000256").mkdir()
    problems = "\n".join(check_contribution(tiny_copy))
    for named in (
        f"dirty commit {manifest['commit']}+dirty",
        "protocol hash mismatch: benchmarks/protocols/tiny.yaml has sha256",
        "made with overrides ['total_frames=64']",
        "missing seed 1: no gdq-n2-s1/result.json",
        "missing file qmix-n2-s0/metrics.csv",
        "missing file summary.csv",
        "checkpoints ['qmix-n2-s1/ckpt-0000000256']",
    ):
        assert named in problems
    # a run made from another commit, or filed under another run's name, is named too
    _edit_json(tiny_copy / "manifest.json", **manifest)
    result = json.loads((tiny_copy / "gdq-n2-s0" / "result.json").read_text())
    result["machine"]["git"], result["seed"] = "f" * 40, 5
    _edit_json(tiny_copy / "gdq-n2-s0" / "result.json", **result)
    problems = "\n".join(check_contribution(tiny_copy))
    assert f"gdq-n2-s0 was made from commit {'f' * 40}" in problems
    assert (
        "gdq-n2-s0/result.json holds the run {'algo': 'gdq', 'n_robots': 2, 'seed': 5" in problems
    )
    assert cli_main(["report", "--check", str(tiny_copy)]) == 1
    assert "missing seed 1" in capsys.readouterr().out
    assert "missing file manifest.json" in check_contribution(tiny_copy.parent)[0]


def test_check_accepts_overrides_that_leave_the_protocol_as_it_is(tiny_copy):
    from torchrl_gdq.bench.contribution import check_contribution

    _edit_json(tiny_copy / "manifest.json", overrides=["axes.algo=[gdq,qmix]", "axes.seed=[0,1]"])
    assert check_contribution(tiny_copy) == []
    _edit_json(tiny_copy / "manifest.json", overrides=["axes.seed=[0]"])  # one seed fewer
    assert "made with overrides ['axes.seed=[0]']" in "\n".join(check_contribution(tiny_copy))


@needs_rliable
def test_two_machines_merge_apart_or_pooled(tiny_copy, tmp_path):
    from torchrl_gdq.bench.report import write_report

    other = Path(shutil.copytree(tiny_copy, tmp_path / "tiny-8core"))
    _edit_json(other / "manifest.json", machine="8core")
    for folder in (tiny_copy, other):  # the protocol keeps machines apart
        sweep = yaml.safe_load((folder / "sweep.yaml").read_text())
        (folder / "sweep.yaml").write_text(yaml.safe_dump({**sweep, "machines": "separate"}))
    with pytest.raises(ValueError, match="give out_dir"):
        write_report([tiny_copy, other])
    md = write_report([tiny_copy, other], tmp_path / "apart", reps=50)["report.md"].read_text()
    label = json.loads((tiny_copy / "manifest.json").read_text())["machine"]
    assert f"| GDQ | 2 ({label}) |" in md and "| GDQ | 2 (8core) |" in md
    for folder in (tiny_copy, other):  # pooled: one row, the seeds of both
        sweep = yaml.safe_load((folder / "sweep.yaml").read_text())
        (folder / "sweep.yaml").write_text(yaml.safe_dump({**sweep, "machines": "pooled"}))
    files = write_report([tiny_copy, other], tmp_path / "pooled", reps=50)
    md = files["report.md"].read_text()
    assert "| GDQ | 2 |" in md and "(8core)" not in md and "| 4/4 |" in md
    seeds = json.loads(files["marl_eval.json"].read_text())["navigation"]["n2"]["gdq"]
    assert set(seeds) == {"seed_0", "seed_1", "seed_0_8core", "seed_1_8core"}
    # folders of two versions of one protocol do not merge
    _edit_json(other / "manifest.json")
    sweep = yaml.safe_load((other / "sweep.yaml").read_text())
    (other / "sweep.yaml").write_text(yaml.safe_dump({**sweep, "protocol_sha256": "1" * 64}))
    with pytest.raises(ValueError, match="different versions of protocol 'tiny'"):
        write_report([tiny_copy, other], tmp_path / "bad", reps=50)
