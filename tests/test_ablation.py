"""benchmarks/ablation.py, learning_speed.py and torchrl_gdq.bench.curves: rows, summaries, tables."""

import csv
import dataclasses
import importlib.util
import json
import math
import re
from pathlib import Path

import pytest

from torchrl_gdq.bench import curves
from torchrl_gdq.bench.sweep import plan_runs
from torchrl_gdq.train import config as config_module
from torchrl_gdq.train.config import _parse_value, config_to_dict, load_config

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    """A benchmark script, imported from its file (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ablation = _script("ablation")
learning_speed = _script("learning_speed")
ALGOS = {"gdq", "gdq_paper", "iql", "vdn", "qmix"}
GDQ_KEYS = {"fit", "global_value_weight", "team_reward", "output"}  # algo.gdq.*
# the nested algo.gdq.* keys and the gdq_paper preset of the GDQ surface; until the config has
# them, the rows that use them cannot build a run (the loose schema test below still checks them)
HAS_GDQ_SECTION = "gdq" in {f.name for f in dataclasses.fields(config_module.AlgoConfig)}


def _needs_gdq_section(overrides: list[str]) -> bool:
    return any(o.startswith("algo.gdq.") or o == "algo=gdq_paper" for o in overrides)


@pytest.mark.parametrize("row", list(ablation.ROWS))
def test_every_builtin_row_names_keys_of_the_config(row):
    """Loose: every key is a config key (or a GDQ key under algo.gdq), and the row flips one."""
    sections = {f.name: f for f in dataclasses.fields(config_module.TrainConfig)}
    defaults = config_to_dict(load_config())
    algo, rest = ablation.split_algo(ablation.ROWS[row][1])
    assert algo in ALGOS
    for item in rest:
        key, value = item.split("=")
        if key.startswith("algo.gdq."):
            assert key.removeprefix("algo.gdq.") in GDQ_KEYS, f"{row}: unknown GDQ key {key}"
            continue
        section, _, leaf = key.partition(".")
        assert section in sections, f"{row}: {key} is not in the config"
        if leaf:
            leaves = {f.name for f in dataclasses.fields(sections[section].default_factory)}
            assert leaf in leaves, f"{row}: {key} is not in the config"
            assert defaults[section][leaf] != _parse_value(value), f"{row} flips nothing: {item}"
    assert rest or row == algo, f"{row} is an algorithm row under another name"


@pytest.mark.parametrize(
    "row",
    [
        pytest.param(
            row,
            marks=pytest.mark.xfail(
                _needs_gdq_section(over) and not HAS_GDQ_SECTION,
                reason="needs the algo.gdq.* keys and the gdq_paper preset",
                strict=True,
            ),
        )
        for row, (_, over) in ablation.ROWS.items()
    ],
)
def test_every_builtin_row_is_a_valid_sweep(tmp_path, row):
    overrides = ablation.ROWS[row][1]
    runs = plan_runs(ablation.row_sweep(row, overrides, [2, 4], [0, 1, 2], 300.0, []), tmp_path)
    algo, rest = ablation.split_algo(overrides)
    assert [(r.algo, r.n_robots, r.seed) for r in runs][:2] == [(algo, 2, 0), (algo, 4, 0)]
    assert len(runs) == 6 and all(r.config["time_budget_s"] == 300.0 for r in runs)
    for item in rest:
        key, value = item.split("=")
        assert runs[0].config[key] == _parse_value(value)


def test_a_row_of_your_own_is_any_config_flip(tmp_path, capsys):
    p = ablation.argparse.ArgumentParser()
    rows = ablation.parse_rows(p, ["iql"], [["tau", "algo=vdn", "algo.tau=0.01"]])
    assert rows == {"iql": ["algo=iql"], "tau": ["algo=vdn", "algo.tau=0.01"]}
    (run, *_) = plan_runs(ablation.row_sweep("tau", rows["tau"], [4], [0], 60.0, []), tmp_path)
    assert (run.algo, run.config["algo.tau"], run.name) == ("vdn", 0.01, "vdn-n4-s0")
    with pytest.raises(SystemExit):
        ablation.main(["--row", "bad", "algo.tau", "--report-only"])
    assert "--row bad: expected NAME key=value" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ablation.main(["--rows", "bogus", "--report-only"])
    assert "unknown row 'bogus'" in capsys.readouterr().err


def _fake_run(folder: Path, rows: list[tuple[float, float, float, float]], unseen: dict) -> None:
    """rows: (time_s, frames, success, collision) as the trainer logs them."""
    folder.mkdir(parents=True)
    with (folder / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "time_s", "train/success", "train/collision"])
        for t, fr, s, c in rows:
            w.writerow([fr, t, s, c])
    result = {"frames": rows[-1][1], "train_time_s": rows[-1][0], "eval": {"test": unseen}}
    (folder / "result.json").write_text(json.dumps(result))


UNSEEN = {"success": 70.0, "collision": 20.0, "reward": 25.0, "steps": 200.0, "timeout": 10.0}


def test_summary_marks_peak_and_first_reach(tmp_path):
    rows = [(100, 1e4, 40.0, 50.0), (290, 3e4, 85.0, 10.0), (310, 3.2e4, 92.0, 5.0),
            (600, 6e4, 70.0, 25.0)]  # fmt: skip
    run = tmp_path / "gdq" / "gdq-n2-s0"
    _fake_run(run, rows, UNSEEN)
    s = curves.summarise_run(run, [300, 600, 900], [3.1e4, 1e5], plateau=(280, 600))
    assert s["plateau"] == pytest.approx((85.0 + 92.0 + 70.0) / 3)  # the rows at 290-600 s
    assert math.isnan(curves.summarise_run(run, [300], plateau=(300, 900))["plateau"])
    steps = curves.summarise_run(run, [300], plateau_steps=(3e4, 6e4))
    assert steps["plateau_steps"] == pytest.approx((85.0 + 92.0 + 70.0) / 3)
    assert s["success@300s"] == 85.0 and s["success@600s"] == 70.0
    assert s["success@31k"] == 85.0 and math.isnan(s["success@100k"])
    assert math.isnan(s["success@900s"])  # the run ended before 15 minutes
    assert (s["t80_s"], s["frames80"], s["t90_s"], s["frames90"]) == (290, 3e4, 310, 3.2e4)
    assert math.isnan(s["t95_s"]) and math.isnan(s["frames95"])  # the peak is 92 %
    assert (s["peak"], s["final"], s["drop"], s["collision"]) == (92.0, 70.0, 22.0, 25.0)
    assert s["decline"] == pytest.approx((85.0 + 92.0) / 2 - 70.0)  # 3-minute means
    assert s["unseen_success"] == 70.0 and s["unseen_steps"] == 200.0


def test_decline_compares_the_best_and_last_window_means():
    times = range(60, 601, 60)
    rising_then_falling = [50, 80, 90, 95, 90, 85, 80, 70, 70, 70]
    curve = [
        {"time_s": t, "train/success": s} for t, s in zip(times, rising_then_falling, strict=True)
    ]
    assert curves.decline(curve, 180) == pytest.approx((90 + 95 + 90) / 3 - 70)
    noisy = [{"time_s": t, "train/success": 90.0 - 10 * (i % 2)} for i, t in enumerate(times)]
    assert curves.decline(noisy, 120) == pytest.approx(0.0)  # a flat plateau's noise
    assert math.isnan(curves.decline(curve[:4], 180))  # shorter than two windows
    assert math.isnan(curves.decline([], 180))


def test_compare_gives_the_difference_and_its_bootstrap_ci():
    gdq = [{"plateau": v} for v in (80.0, 82.0, 84.0)]
    iql = [{"plateau": v} for v in (70.0, 72.0)]
    summaries = {("gdq", 4): gdq, ("iql", 4): iql, ("iql", 2): iql, ("vdn", 4): iql[:1]}
    labels = {k: ablation.ROWS[k][0] for k in ("gdq", "iql", "vdn")}
    lines = ablation.compare(summaries, labels, ["iql", "vdn"], "plateau").splitlines()
    assert len(lines) == 2 + 4  # N = 4 only: gdq and vdn against iql, gdq and iql against vdn
    gdq_iql = next(line for line in lines if line.startswith("| GDQ") and "| IQL |" in line)
    cells = [c.strip() for c in gdq_iql.strip("|").split("|")]
    assert cells[2:6] == ["4", "3 / 2", "82.0 ± 2.0", "71.0 ± 1.4"]
    point, lo, hi = map(float, re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", cells[6]).groups())
    assert point == 11.0 and 8.0 <= lo < point < hi <= 14.0  # bounded by the extreme seeds
    assert cells[7] == "1.00 [1.00, 1.00]"  # every GDQ seed beats every IQL seed
    assert lines[-1].split("|")[-4:-1] == [" - "] * 3  # one VDN seed: no interval


def test_compare_pairs_the_seeds_both_rows_ran():
    gdq = [{"seed": s, "plateau": v} for s, v in ((0, 80.0), (1, 90.0), (2, 70.0), (3, 75.0))]
    iql = [{"seed": s, "plateau": v} for s, v in ((0, 79.0), (1, 88.0), (2, 69.0), (5, 82.0))]
    labels = {"gdq": "GDQ", "iql": "IQL"}
    md = ablation.compare({("gdq", 4): gdq, ("iql", 4): iql}, labels, ["iql"], "plateau")
    cells = [c.strip() for c in md.splitlines()[2].strip("|").split("|")]
    _, lo, hi = map(float, re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", cells[6]).groups())
    assert lo < 0.0 < hi  # independent resampling: no sign
    paired = re.fullmatch(r"(\S+) \[(\S+), (\S+)\] \((\d+)\)", cells[8]).groups()
    d, lo, hi, pairs = (*map(float, paired[:3]), int(paired[3]))
    assert (pairs, d) == (3, 1.3)  # differences 1, 2 and 1
    assert 1.0 <= lo < d < hi <= 2.0


def test_report_averages_over_seeds_and_compares(tmp_path):
    for seed, (gdq, iql) in enumerate([(80.0, 84.0), (82.0, 88.0)]):
        _fake_run(tmp_path / "gdq" / f"gdq-n4-s{seed}", [(300, 3e4, gdq, 5.0)], UNSEEN)
        _fake_run(tmp_path / "iql" / f"iql-n4-s{seed}", [(300, 3e4, iql, 5.0)], UNSEEN)
    argv = ["--report-only", "--rows", "gdq", "--compare", "iql", "--robots", "2", "4"]
    assert ablation.main([*argv, "--marks", "300", "--results", str(tmp_path)]) == 0
    md = (tmp_path / "table.md").read_text()
    assert "| GDQ, navigation defaults | 4 | 2 | 81.0 ± 1.4 |" in md
    assert "| IQL | 4 | 2 | 86.0 ± 2.8 |" in md  # the reference is in the table too
    versus = (tmp_path / "compare.md").read_text()
    assert "| 4 | 2 / 2 | 81.0 ± 1.4 | 86.0 ± 2.8 | -5.0 [" in versus
    assert "| 0.00 [0.00, 0.00] |" in versus and "-5.0 [-6.0, -4.0] (2) |" in versus
    assert (tmp_path / "compare.png").stat().st_size > 1000
    assert (tmp_path / "ablation.png").stat().st_size > 1000
    speed = learning_speed.table(curves.collect(tmp_path, ["gdq"], [4], marks=[300]))
    assert "| gdq | 4 | 2 | 300 ± 0 | 30 ± 0 | 2/2 | - | 0/2 | - | 0/2 | 81.0 ± 1.4 |" in speed


@pytest.mark.parametrize("script", [ablation, learning_speed])
def test_report_without_finished_runs_names_the_folder(tmp_path, capsys, script):
    _fake_run(tmp_path / "iql" / "iql-n4-s0", [(300, 3e4, 40.0, 50.0)], UNSEEN)
    argv = ["--report-only", "--robots", "8", "--results", str(tmp_path)]
    with pytest.raises(SystemExit) as exit_info:  # the runs are at N = 4, not 8
        script.main([*argv, "--rows", "iql"] if script is ablation else argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "no finished runs of rows" in err and f"N = [8] under {tmp_path}/" in err


def test_windows_are_checked_before_any_run(capsys):
    with pytest.raises(SystemExit):
        ablation.main(["--rows", "gdq", "--plateau-steps", "60000", "0"])
    assert "--plateau-steps 60000 0: expected 0 <= START < END" in capsys.readouterr().err
