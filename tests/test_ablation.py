"""benchmarks/ablation.py and learning_speed.py: every row is a valid config; summaries by hand."""

import csv
import json
import math
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import ablation  # noqa: E402
import learning_speed  # noqa: E402

from torchrl_gdq.bench.sweep import plan_runs  # noqa: E402
from torchrl_gdq.train.config import _parse_value, config_to_dict, load_config  # noqa: E402


@pytest.mark.parametrize("slug", list(ablation.ROWS))
def test_every_row_is_a_valid_sweep_that_flips_its_switch(tmp_path, slug):
    label, algo, overrides = ablation.ROWS[slug]
    runs = plan_runs(ablation.row_sweep(slug, [2, 4], [0, 1, 2], 300.0, []), tmp_path)
    assert [(r.algo, r.n_robots, r.seed) for r in runs][:2] == [(algo, 2, 0), (algo, 4, 0)]
    assert len(runs) == 6 and all(r.config["time_budget_s"] == 300.0 for r in runs)
    effective = dict(item.split("=") for item in overrides)  # the last of a key wins
    for key, value in effective.items():
        assert runs[0].config[key] == _parse_value(value)
    # each row's own switches flip its base: the paper's reading, or today's defaults
    own, start = overrides, []
    if slug in ablation._FLIPS_OF_PAPER:
        own, start = ablation._FLIPS_OF_PAPER[slug][2], ablation.PAPER
    base = config_to_dict(load_config(overrides=start))
    for item in own:
        key, value = item.split("=")
        section, leaf = key.split(".")
        if slug in ablation.FORMER_FLIPS:  # its switch is a default now
            assert base[section][leaf] == _parse_value(value), f"{slug} is not the defaults"
            continue
        assert base[section][leaf] != _parse_value(value), f"{slug} flips nothing: {item}"


def test_the_paper_row_and_the_chosen_defaults():
    """``paper`` holds the defaults until session 12; ``fit-action`` is today's defaults, and
    ``others-only-linear-mean-geodesic`` those of sessions 12-17 (the paper's estimator fit)."""
    defaults = config_to_dict(load_config())
    paper = config_to_dict(load_config(overrides=ablation.PAPER))
    assert paper["env"]["progress"] == "euclidean" and paper["algo"]["branch_loss"] == "each"
    assert paper["algo"]["estimator_num_cells"] == [64, 64]
    assert defaults["algo"]["estimator_num_cells"] == []
    same = [
        slug
        for slug, (_, algo, overrides) in ablation.ROWS.items()
        if algo == "gdq" and config_to_dict(load_config(overrides=overrides)) == defaults
    ]
    assert same == ["defaults", "fit-action"]
    state_fit = load_config(overrides=ablation.ROWS["others-only-linear-mean-geodesic"][2])
    assert config_to_dict(load_config(overrides=["algo.estimator_fit=state"])) == config_to_dict(
        state_fit
    )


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


def test_summary_marks_peak_drop_and_first_reach(tmp_path):
    rows = [(100, 1e4, 40.0, 50.0), (290, 3e4, 85.0, 10.0), (310, 3.2e4, 92.0, 5.0),
            (600, 6e4, 70.0, 25.0)]  # fmt: skip
    _fake_run(tmp_path / "defaults" / "gdq-n2-s0", rows, UNSEEN)
    s = ablation.summarise_run(
        tmp_path / "defaults" / "gdq-n2-s0", [300, 600, 900], [3.1e4, 1e5], plateau=(280, 600)
    )
    assert s["plateau"] == pytest.approx((85.0 + 92.0 + 70.0) / 3)  # the rows at 290-600 s
    late = ablation.summarise_run(tmp_path / "defaults" / "gdq-n2-s0", [300], plateau=(300, 900))
    assert math.isnan(late["plateau"])  # the run ended before the window did
    steps = ablation.summarise_run(
        tmp_path / "defaults" / "gdq-n2-s0", [300], plateau_steps=(3e4, 6e4)
    )
    assert steps["plateau_steps"] == pytest.approx((85.0 + 92.0 + 70.0) / 3)  # 30k-60k env steps
    assert s["success@300s"] == 85.0 and s["success@600s"] == 70.0
    assert s["success@31k"] == 85.0 and math.isnan(s["success@100k"])  # at 31k env steps
    assert math.isnan(s["success@900s"])  # the run ended before 15 minutes
    assert (s["t80_s"], s["frames80"], s["t90_s"], s["frames90"]) == (290, 3e4, 310, 3.2e4)
    assert math.isnan(s["t95_s"]) and math.isnan(s["frames95"])  # the peak is 92 %
    assert (s["peak"], s["final"], s["drop"], s["collision"]) == (92.0, 70.0, 22.0, 25.0)
    # the 3-minute means at 290, 310 and 600 s: 85, (85 + 92) / 2 and 70
    assert s["decline"] == pytest.approx((85.0 + 92.0) / 2 - 70.0)
    assert s["unseen_success"] == 70.0 and s["unseen_steps"] == 200.0


def test_decline_compares_the_best_and_last_window_means():
    times = range(60, 601, 60)
    rising_then_falling = [50, 80, 90, 95, 90, 85, 80, 70, 70, 70]
    curve = [
        {"time_s": t, "train/success": s} for t, s in zip(times, rising_then_falling, strict=True)
    ]
    # 3-point means from t = 180 s: best (90 + 95 + 90) / 3 at 300 s, last 70
    assert ablation._decline(curve, 180) == pytest.approx((90 + 95 + 90) / 3 - 70)
    # a flat plateau's noise: peak - final is 10 points, the 2-point means never move
    noisy = [{"time_s": t, "train/success": 90.0 - 10 * (i % 2)} for i, t in enumerate(times)]
    assert ablation._decline(noisy, 120) == pytest.approx(0.0)
    assert math.isnan(ablation._decline(curve[:2], 180))  # shorter than one window
    # 240 s: the best and the last 3-minute windows would share 2 of their 3 minutes
    assert math.isnan(ablation._decline(curve[:4], 180))
    assert ablation._decline(curve[:6], 180) == pytest.approx(
        (90 + 95 + 90) / 3 - (95 + 90 + 85) / 3
    )
    assert math.isnan(ablation._decline([], 180))


def test_compare_gives_the_difference_and_its_bootstrap_ci():
    gdq = [{"plateau": v} for v in (80.0, 82.0, 84.0)]
    iql = [{"plateau": v} for v in (70.0, 72.0)]
    summaries = {("defaults", 4): gdq, ("iql", 4): iql, ("iql", 2): iql, ("vdn", 4): iql[:1]}
    md = ablation.compare(summaries, ["iql", "vdn"], "plateau")
    lines = md.splitlines()
    # N = 4 only: defaults and vdn against iql, then defaults and iql against vdn
    assert len(lines) == 2 + 4
    gdq_iql = next(line for line in lines if line.startswith("| GDQ") and "| IQL" in line)
    cells = [c.strip() for c in gdq_iql.strip("|").split("|")]
    assert cells[2:6] == ["4", "3 / 2", "82.0 ± 2.0", "71.0 ± 1.4"]
    point, lo, hi = map(float, re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", cells[6]).groups())
    assert point == 11.0 and 8.0 <= lo < point < hi <= 14.0  # bounded by the extreme seeds
    assert cells[7] == "1.00 [1.00, 1.00]"  # every GDQ seed beats every IQL seed
    assert lines[-1].split("|")[-4:-1] == [" - "] * 3  # one VDN seed: no interval
    assert cells[8] == "-"  # summaries without seeds: no pairs


def test_compare_pairs_the_seeds_both_rows_ran():
    # seed 3 of GDQ and seed 5 of IQL have no partner; the pairs differ by 1 or 2 points,
    # while the seeds' spread (20 points) hides that from the independent bootstrap
    gdq = [{"seed": s, "plateau": v} for s, v in ((0, 80.0), (1, 90.0), (2, 70.0), (3, 75.0))]
    iql = [{"seed": s, "plateau": v} for s, v in ((0, 79.0), (1, 88.0), (2, 69.0), (5, 82.0))]
    md = ablation.compare({("defaults", 4): gdq, ("iql", 4): iql}, ["iql"], "plateau")
    cells = [c.strip() for c in md.splitlines()[2].strip("|").split("|")]
    assert cells[3] == "4 / 4"
    _, lo, hi = map(float, re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", cells[6]).groups())
    assert lo < 0.0 < hi  # independent resampling: no sign
    paired = re.fullmatch(r"(\S+) \[(\S+), (\S+)\] \((\d+)\)", cells[8]).groups()
    d, lo, hi, pairs = (*map(float, paired[:3]), int(paired[3]))
    assert (pairs, d) == (3, 1.3)  # differences 1, 2 and 1, printed to 0.1
    assert 1.0 <= lo < d < hi <= 2.0  # resampled means of the pairs stay within them


def test_tables_average_over_seeds(tmp_path):
    for seed, final in enumerate([60.0, 80.0]):
        rows = [(100, 1e4, 50.0, 30.0), (300, 3e4, final, 10.0)]
        _fake_run(tmp_path / "defaults" / f"gdq-n4-s{seed}", rows, UNSEEN)
    summaries = ablation.collect(tmp_path, ["defaults", "iql"], [2, 4], marks=[300])
    assert list(summaries) == [("defaults", 4)]  # no iql runs, no N=2 runs
    md = ablation.table(summaries, [300])
    assert f"| {ablation.ROWS['defaults'][0]} | 4 | 2 | 70.0 ± 14.1 |" in md
    (only_seed_1,) = ablation.collect(tmp_path, ["defaults"], [4], marks=[300], seeds=[1, 7])[
        ("defaults", 4)
    ]
    assert only_seed_1["success@300s"] == 80.0
    summaries = ablation.collect(tmp_path, ["defaults"], [4], marks=[300], plateau=(0, 300))
    md = ablation.table(summaries, [300], plateau=(0, 300))
    assert "| success % at 5 min | mean success % over 0-5 min | peak % |" in md
    assert "| 4 | 2 | 70.0 ± 14.1 | 60.0 ± 7.1 |" in md  # (50 + 60) / 2 and (50 + 80) / 2
    speed = learning_speed.table(summaries)
    assert "| gdq | 4 | 2 | 300 | 30 | 1/2 | - | 0/2 | - | 0/2 | 70.0 ± 14.1 |" in speed
    ablation.plot(tmp_path, ["defaults"], [4], tmp_path / "a.png")
    assert (tmp_path / "a.png").stat().st_size > 1000
    _fake_run(tmp_path / "defaults" / "gdq-n4-s1-corridor", rows, UNSEEN)  # another map's run
    assert len(ablation.finished_runs(tmp_path, "defaults", 4, seeds=[1])) == 2


def test_unknown_row_is_refused(capsys):
    with pytest.raises(SystemExit):
        ablation.main(["--rows", "bogus", "--list"])
    assert "unknown rows ['bogus']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ablation.main(["--rows", "defaults", "--compare", "iql", "nope", "--list"])
    assert "unknown rows ['nope']" in capsys.readouterr().err


def test_report_compares_against_a_reference_row(tmp_path):
    for seed, (gdq, iql) in enumerate([(80.0, 84.0), (82.0, 88.0)]):
        _fake_run(tmp_path / "defaults" / f"gdq-n4-s{seed}", [(300, 3e4, gdq, 5.0)], UNSEEN)
        _fake_run(tmp_path / "iql" / f"iql-n4-s{seed}", [(300, 3e4, iql, 5.0)], UNSEEN)
    argv = ["--report-only", "--rows", "defaults", "--compare", "iql", "--robots", "4"]
    ablation.main([*argv, "--marks", "300", "--results", str(tmp_path)])
    assert (
        "| IQL (independent dueling DDQN) | 4 | 2 | 86.0 ± 2.8 |"
        in (tmp_path / "table.md").read_text()
    )  # the reference is in the table too
    versus = (tmp_path / "compare.md").read_text()
    assert "| 4 | 2 / 2 | 81.0 ± 1.4 | 86.0 ± 2.8 | -5.0 [" in versus  # at 5 min
    assert "| 0.00 [0.00, 0.00] |" in versus
    assert (tmp_path / "compare.png").stat().st_size > 1000  # every seed's value


def test_learning_speed_reads_each_protocols_rows(tmp_path, capsys):
    rows = [(100, 1e4, 50.0, 30.0), (300, 3e4, 85.0, 10.0)]
    _fake_run(tmp_path / "iql-geodesic" / "iql-n4-s0", rows, UNSEEN)
    _fake_run(tmp_path / "iql" / "iql-n4-s0", [(300, 3e4, 40.0, 50.0)], UNSEEN)
    _fake_run(tmp_path / "iql-mean-geodesic" / "iql-n4-s0", [(300, 3e4, 91.0, 5.0)], UNSEEN)
    argv = ["--report-only", "--algos", "iql", "--robots", "4", "--results", str(tmp_path)]
    learning_speed.main([*argv, "--protocol", "paper-geodesic"])
    geodesic = (tmp_path / "learning_speed_paper-geodesic.md").read_text()
    assert "| iql | 4 | 1 | 300 | 30 | 1/1 | - | 0/1 | - | 0/1 | 85.0 |" in geodesic
    learning_speed.main([*argv, "--protocol", "paper"])
    assert (
        "| iql | 4 | 1 | - | - | 0/1 | - | 0/1 | - | 0/1 | 40.0 |"
        in (tmp_path / "learning_speed_paper.md").read_text()
    )
    learning_speed.main(argv)  # today's defaults: IQL fitting the branches' mean, geodesic
    assert (
        "| iql | 4 | 1 | 300 | 30 | 1/1 | 300 | 1/1 | - | 0/1 | 91.0 |"
        in (tmp_path / "learning_speed.md").read_text()
    )


@pytest.mark.parametrize("script", [ablation, learning_speed])
def test_report_without_finished_runs_names_the_folder(tmp_path, capsys, script):
    _fake_run(tmp_path / "iql" / "iql-n4-s0", [(300, 3e4, 40.0, 50.0)], UNSEEN)
    with pytest.raises(SystemExit) as exit_info:  # the runs are at N = 4, not 8
        script.main(["--report-only", "--robots", "8", "--results", str(tmp_path)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "no finished runs of rows" in err and f"N = [8] under {tmp_path}/" in err
    assert not (tmp_path / "table.md").exists() and not (tmp_path / "learning_speed.md").exists()


def _value_run(folder: Path, rows: list[tuple], td: bool = False) -> None:
    """rows: (frames, V_i mean, V_G mean or None) as the trainer logs them (IQL: no V_G);
    with ``td``, the robots' mean |TD| is V_i / 10 (runs saved before it was logged lack it)."""
    folder.mkdir(parents=True)
    with (folder / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        td_col = ["loss/agent_td_abs_mean"] if td else []
        w.writerow(["frames", "time_s", "loss/agent_value_mean", "loss/global_value_mean", *td_col])
        for fr, v, vg in rows:
            w.writerow([fr, fr / 1000, v, "" if vg is None else vg, *([v / 10] if td else [])])
    (folder / "result.json").write_text("{}")


def test_value_offset_reads_v_and_the_estimators_offset(tmp_path, capsys):
    import value_offset

    for seed, (v, vg) in enumerate([(2.0, 1.8), (3.0, 3.0)]):
        rows = [(1e4, 0.5, 0.5), (5e4, v, vg), (9e4, 9.0, 9.0)]
        _value_run(tmp_path / "defaults" / f"gdq-n4-s{seed}", rows)
    _value_run(tmp_path / "iql" / "iql-n4-s0", [(1e4, 0.4, None), (5e4, 2.6, None)], td=True)
    _value_run(tmp_path / "vdn" / "vdn-n4-s0", [(1e4, 0.4, 0.9), (5e4, 2.6, 5.3)])  # Q_tot
    md = value_offset.table(tmp_path, ["defaults", "iql", "vdn"], 4, [5e4, 1e5], None)
    assert f"| {ablation.ROWS['vdn'][0]} | 1 | 2.60 | - | - | - |" in md
    # V at 50k: 2.0 and 3.0; offset -0.2 and 0; at 100k every run has ended: "-"
    assert f"| {ablation.ROWS['defaults'][0]} | 2 | 2.50 ± 0.71 | - | -0.100 ± 0.141 | - |" in md
    assert f"| {ablation.ROWS['iql'][0]} | 1 | 2.60 | - | - | - | 0.260 | - |" in md  # |TD|
    assert "| -0.100 ± 0.141 | - | - | - |" in md  # no |TD| logged: "-"
    assert value_offset.main(["--results", str(tmp_path), "--rows", "defaults", "iql"]) == 0
    assert (tmp_path / "value-offset-n4.png").stat().st_size > 1000
    assert value_offset.main(["--results", str(tmp_path), "--rows", "iql", "--robots", "2"]) == 1
    assert "no finished runs of ['iql'] at N=2" in capsys.readouterr().err


def test_report_compares_at_equal_env_steps(tmp_path, capsys):
    for seed, (gdq, iql) in enumerate([(80.0, 84.0), (82.0, 88.0)]):
        rows = [(300, 3e4, gdq, 5.0), (600, 6e4, 90.0, 5.0)]
        _fake_run(tmp_path / "defaults" / f"gdq-n4-s{seed}", rows, UNSEEN)
        _fake_run(tmp_path / "iql" / f"iql-n4-s{seed}", [(300, 3e4, iql, 5.0), *rows[1:]], UNSEEN)
    argv = ["--report-only", "--rows", "defaults", "--compare", "iql", "--robots", "4"]
    argv += ["--marks", "600", "--frame-marks", "30000", "--results", str(tmp_path)]
    ablation.main([*argv, "--compare-at", "30000"])
    versus = (tmp_path / "compare.md").read_text()
    assert versus.startswith("On the success % at 30k env steps:")
    assert "| 4 | 2 / 2 | 81.0 ± 1.4 | 86.0 ± 2.8 | -5.0 [" in versus  # not the 90 at 600 s
    assert "-5.0 [-6.0, -4.0] (2) |" in versus  # the pairs: -4 and -6
    with pytest.raises(SystemExit):
        ablation.main([*argv, "--compare-at", "50000"])
    assert "--compare-at 50000 is not one of --frame-marks [30000.0]" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # an inverted window: refused before any run or report
        ablation.main([*argv, "--plateau-steps", "60000", "0"])
    assert "--plateau-steps 60000 0: expected 0 <= START < END" in capsys.readouterr().err
    ablation.main([*argv, "--plateau-steps", "0", "60000"])  # the means over 0-60k env steps
    versus = (tmp_path / "compare.md").read_text()
    assert versus.startswith("On the mean success % over 0k-60k steps:")
    assert "-2.5 [-3.0, -2.0] (2) |" in versus  # the pairs' means: (80 + 90 - 84 - 90) / 2, -3
