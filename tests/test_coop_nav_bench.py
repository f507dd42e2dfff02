"""The cooperative-navigation benchmark: its report on hand-made results (numbers checked by
hand), the marl-eval JSON layout, the CLI's refusals and dry run, and ``--quick`` end to end."""

from __future__ import annotations

import csv
import doctest
import importlib.util
import json
import sys
from pathlib import Path

import pytest
from conftest import needs_rliable

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def coop_nav():
    """``benchmarks/coop_nav.py`` as a module."""
    spec = importlib.util.spec_from_file_location("coop_nav_bench", ROOT / "benchmarks/coop_nav.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass resolves annotations through sys.modules
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


# (backend, algo) -> greedy (reward, distance, collision %) of seed 0; seed s adds s * STEP
GREEDY = {
    ("vmas", "gdq"): (-118.0, 0.40, 2.0),
    ("vmas", "qmix"): (-123.0, 0.45, 4.0),
    ("pettingzoo", "gdq"): (-21.0, 0.50, 6.0),
    ("pettingzoo", "qmix"): (-20.0, 0.52, 5.0),
}
STEP = (-2.0, 0.01, 1.0)
TRAIN_OFFSET = -10.0  # the training window's reward (with exploration) is 10 lower
METRIC_KEYS = ("episode_reward", "landmark_distance", "collision_percentage")


def _write_fixture(root: Path, short_run: str = "qmix-n3-s2") -> list[Path]:
    """Two sweep folders (vmas, pettingzoo) as a sweep leaves them: result.json + metrics.csv."""
    for (backend, algo), first in GREEDY.items():
        for seed in range(3):
            name = f"{algo}-n3-s{seed}"
            run = root / backend / name
            run.mkdir(parents=True)
            values = {k: v + seed * d for k, v, d in zip(METRIC_KEYS, first, STEP, strict=True)}
            train = {**values, "episode_reward": values["episode_reward"] + TRAIN_OFFSET}
            last = 768 if (backend, name) == ("vmas", short_run) else 1024
            with (run / "metrics.csv").open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["frames", "time_s", *(f"train/{k}" for k in METRIC_KEYS)])
                for i, frames in enumerate(range(256, last + 1, 256)):
                    w.writerow([frames, i, train["episode_reward"] - 10 + 2 * i, 0.6, 1.0])
            result = {
                "format": 1, "name": name, "env": "coop_nav", "algo": algo, "n_robots": 3,
                "seed": seed, "map": "train", "frames": last, "updates": 40,
                "train_time_s": 100.0 + seed, "wall_time_s": 110.0 + 10 * seed,
                "epochs_per_robot": float("nan"), "train": {**train, "episodes": 100.0},
                "eval": {"train": {**values, "episodes": 320.0}},
                "evaluation": {"maps": ["train"], "steps": 500, "num_envs": 16, "seed": 12345},
                "status": "started", "machine": {"host": "fixture-host", "cpu": "Test CPU",
                                                 "cores": 2},
                "config": {"total_frames": last, "time_budget_s": 0.0,
                           "env": {"name": "coop_nav", "backend": backend}},
            }  # fmt: skip
            (run / "result.json").write_text(json.dumps(result))
    return [root / "vmas", root / "pettingzoo"]


@needs_rliable
def test_report_of_hand_made_results(tmp_path):
    from torchrl_gdq.bench.report import write_report

    dirs = _write_fixture(tmp_path / "results")
    out = tmp_path / "report"
    files = write_report(dirs, out, reps=100, command="coop fixture", plots=False)
    assert set(files) == {"marl_eval.json", "results.csv", "summary.csv", "poi.csv", "report.md"}

    # summary: mean and sample std of 3 seeds by hand; the IQM of 3 values is their mean
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert {r["task"] for r in rows} == {"vmas", "pettingzoo"}  # no IQM across backends
    assert len(rows) == 2 * 2 * 2 * 3  # algos x backends x splits x metrics

    def row(algo, backend, split, metric):
        (r,) = [r for r in rows if (r["algo"], r["backend"], r["split"], r["metric"])
                == (algo, backend, split, metric)]  # fmt: skip
        return {k: float(r[k]) for k in ("mean", "std", "iqm", "iqm_ci_low", "iqm_ci_high", "runs")}

    r = row("gdq", "vmas", "eval", "episode_reward")  # -118, -120, -122
    assert (r["mean"], r["std"], r["runs"]) == (pytest.approx(-120.0), pytest.approx(2.0), 3)
    assert r["iqm"] == pytest.approx(-120.0) and r["iqm_ci_low"] <= -120.0 <= r["iqm_ci_high"]
    assert row("gdq", "vmas", "train", "episode_reward")["mean"] == pytest.approx(-130.0)
    r = row("qmix", "pettingzoo", "eval", "landmark_distance")  # 0.52, 0.53, 0.54
    assert (r["mean"], r["std"]) == (pytest.approx(0.53), pytest.approx(0.01))

    # marl-eval JSON: backend -> simple_spread -> algo -> seed_k -> step_k / absolute_metrics
    data = json.loads((out / "marl_eval.json").read_text())
    assert set(data) == {"vmas", "pettingzoo"} and set(data["vmas"]) == {"simple_spread"}
    assert set(data["vmas"]["simple_spread"]) == {"gdq", "qmix"}
    seed1 = data["vmas"]["simple_spread"]["gdq"]["seed_1"]
    assert seed1["absolute_metrics"]["return"] == [-120.0]
    assert seed1["absolute_metrics"]["landmark_distance"] == [pytest.approx(0.41)]
    assert seed1["absolute_metrics"]["collision_percentage"] == [3.0]
    # the grid of the task's shortest run (vmas qmix-n3-s2: 768 frames, 3 rows) for all of it
    steps = sorted(k for k in seed1 if k.startswith("step_"))
    assert steps == ["step_0", "step_1", "step_2"] and seed1["step_2"]["step_count"] == 768
    assert seed1["step_1"]["return"] == [pytest.approx(-140.0 + 2.0)]  # train reward - 10 + 2i
    assert set(seed1["step_0"]) == {"step_count", "return", "landmark_distance",
                                    "collision_percentage", "final_landmark_distance",
                                    "collision_episode_percentage"}  # fmt: skip
    pz = data["pettingzoo"]["simple_spread"]["qmix"]["seed_0"]
    assert len([k for k in pz if k.startswith("step_")]) == 4  # its own grid: 1024 frames

    # results.csv: the training window and the greedy evaluation in separate columns
    res = list(csv.DictReader((out / "results.csv").open()))
    first = next(r for r in res if r["name"] == "gdq-n3-s0" and r["group"] == "vmas")
    assert float(first["train_episode_reward"]) == -128.0
    assert float(first["eval_train_episode_reward"]) == -118.0

    # P(GDQ better), counting the seed pairs by hand (a tie counts one half)
    poi = {(r["other"], r["task"], r["metric"]): float(r["probability"])
           for r in csv.DictReader((out / "poi.csv").open())}  # fmt: skip
    assert poi[("qmix", "vmas", "episode_reward")] == 1.0  # -118..-122 vs -123..-127
    # fewer collisions: [2, 3, 4] vs [4, 5, 6]: 8 pairs lower, 1 tie (4, 4)
    assert poi[("qmix", "vmas", "collision_percentage")] == pytest.approx(8.5 / 9)
    # [-21, -23, -25] vs [-20, -22, -24]: -21 > -22, -24 and -23 > -24
    assert poi[("qmix", "pettingzoo", "episode_reward")] == pytest.approx(3 / 9)

    md = (out / "report.md").read_text()
    assert "coop fixture" in md and "Test CPU" in md
    assert "| GDQ | VMAS | -120.0 ± 2.0 | -120.0 [" in md
    assert "| QMIX | mpe2 (PettingZoo) | -22.0 ± 2.0 | -22.0 [" in md
    assert "- VMAS, greedy, reward: GDQ -120.0, QMIX -125.0" in md
    assert "- VMAS, greedy, collisions %: GDQ 3.00, QMIX 5.00" in md
    assert "- mpe2 (PettingZoo), greedy, reward: QMIX -22.0, GDQ -23.0" in md
    assert "VMAS: GDQ's mean reward >= QMIX's: training yes (-130.0 vs -135.0); greedy yes" in md
    assert "mpe2 (PettingZoo): GDQ's mean reward >= QMIX's: training no" in md
    assert "Longest run: 130 s." in md
    assert "GDQ > QMIX > VDN, IQL" in md  # the paper's ordering beside ours


@needs_rliable
def test_write_report_hands_a_coop_nav_folder_to_the_coop_nav_report(tmp_path):
    from torchrl_gdq.bench.report import write_report

    vmas, _ = _write_fixture(tmp_path / "results")
    files = write_report(vmas, reps=50, plots=False)
    data = json.loads(files["marl_eval.json"].read_text())
    assert list(data) == ["vmas"] and files["report.md"].parent == vmas / "report"


def test_cli_refuses_bad_input(coop_nav, capsys, tmp_path):
    for argv, message in (
        (["--algos", "gdq", "ppo"], "invalid choice: 'ppo'"),
        (["--backend", "gym"], "--backend 'gym' is not a backend: expected vmas, pettingzoo"),
        (["--seeds", "1", "1"], "--seeds [1, 1]: expected distinct integers >= 0"),
        (["--frames", "0"], "--frames 0: expected an integer >= 1"),
    ):
        with pytest.raises(SystemExit) as exit_:
            coop_nav.main([*argv, "--dry-run", "--results", str(tmp_path)])
        assert exit_.value.code == 2
        assert message in capsys.readouterr().err, argv
    # a bad config value is named (by the sweep) before anything runs
    assert coop_nav.main(["algo.n_step=0", "--dry-run", "--results", str(tmp_path)]) == 2
    assert "algo.n_step=0" in capsys.readouterr().err


def test_dry_run_lists_the_runs_and_their_cost(coop_nav, capsys, tmp_path):
    argv = ["--backend", "mpe2", "vmas", "--frames", "30000", "--results", str(tmp_path)]
    assert coop_nav.main([*argv, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.index("pettingzoo: 20 runs") < out.index("vmas: 20 runs")
    assert "30000 frames" in out and "iql-n3-s4" in out and "estimated total" in out
    # --frames keeps the protocol's share of the budget for epsilon's annealing (VMAS: 60k of
    # 300k, mpe2: 16k of 40k)
    args = coop_nav._parser().parse_args(["--frames", "30000"])
    overrides = coop_nav._sweep_overrides(args, "vmas", [0])
    assert "total_frames=30000" in overrides and "exploration.anneal_frames=6000" in overrides
    overrides = coop_nav._sweep_overrides(args, "pettingzoo", [0])
    assert "exploration.anneal_frames=12000" in overrides


def test_cost_model_example(coop_nav):
    runner = doctest.DocTestRunner()
    for test in doctest.DocTestFinder().find(coop_nav.estimate_seconds, globs=vars(coop_nav)):
        runner.run(test)
    assert runner.failures == 0 and runner.tries > 0


@needs_rliable
def test_quick_end_to_end(coop_nav, tmp_path, capsys):
    """``--quick``: 2 algorithms x 1 seed on VMAS in this process, the report, the publication."""
    results, publish = tmp_path / "results", tmp_path / "published"
    argv = ["--quick", "--backend", "vmas", "--algos", "gdq", "iql", "--workers", "0",
            "--results", str(results), "--reps", "50", "--no-progress", "--publish", str(publish),
            "--machine", "box"]  # fmt: skip
    assert coop_nav.main(argv) == 1  # published, but a --quick sweep is not the protocol
    for algo in ("gdq", "iql"):
        result = json.loads((results / "vmas" / f"{algo}-n3-s0" / "result.json").read_text())
        assert result["env"] == "coop_nav" and result["config"]["env"]["backend"] == "vmas"
        assert result["frames"] == 512 and result["eval"]["train"]["episodes"] == 4  # 2 x 50/25
        assert result["wall_time_s"] > 0
    md = (results / "report" / "report.md").read_text()
    assert "coop_nav_vmas-quick" in md and "| IQL | VMAS |" in md
    assert "python benchmarks/coop_nav.py --backend vmas --algos gdq iql --seeds 0 --quick" in md
    dest = publish / "coop_nav_vmas-quick-box"
    for name in ("report.md", "marl_eval.json", "results.csv", "summary.csv", "manifest.json",
                 "learning_curves.png", "gdq-n3-s0/result.json", "iql-n3-s0/metrics.csv"):  # fmt: skip
        assert (dest / name).is_file(), name
    assert (dest / "learning_curves.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(dest.glob("**/ckpt-*"))
    err = capsys.readouterr().err
    assert "not publishable: made with overrides" in err and "missing seed" not in err
    # rerun: both runs are finished, nothing trains again
    assert coop_nav.main(argv) == 1
    assert "report:" in capsys.readouterr().out
