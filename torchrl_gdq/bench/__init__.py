"""Benchmarks: protocols run as resumable multi-seed sweeps, rliable statistics, reports, and
contribution folders that anyone can add to ``docs/results``.

- :mod:`~torchrl_gdq.bench.protocol`: the protocol (sweep) file and its runs.
- :mod:`~torchrl_gdq.bench.run`: one run: train or continue, evaluate greedily, ``result.json``.
- :mod:`~torchrl_gdq.bench.provenance`: the commit, versions and machine of a run.
- :mod:`~torchrl_gdq.bench.sweep`: :func:`run_sweep` in local processes, in-process or on Ray.
- :mod:`~torchrl_gdq.bench.stats`: mean ± std, IQM with stratified-bootstrap CIs and the
  probability of improvement, all computed by ``rliable``.
- :mod:`~torchrl_gdq.bench.results`, :mod:`~torchrl_gdq.bench.marl_eval`,
  :mod:`~torchrl_gdq.bench.tables`, :mod:`~torchrl_gdq.bench.plots`: the runs a report reads,
  the marl-eval JSON, the shared tables, the PNG plots.
- :mod:`~torchrl_gdq.bench.navigation_report`, :mod:`~torchrl_gdq.bench.coop_nav_report`: the
  two reports; :mod:`~torchrl_gdq.bench.report`: :func:`write_report` of one or several folders.
- :mod:`~torchrl_gdq.bench.contribution`: the contribution folder, its manifest and its check.

The reports need the ``bench`` extra (``pip install -e '.[bench]'``); they are imported on
first use so that the sweep runs without it.
"""

from torchrl_gdq.bench.sweep import (
    EvaluationSpec,
    RunSpec,
    SweepError,
    SweepSpec,
    SweepSummary,
    execute_run,
    load_sweep,
    plan_runs,
    run_name,
    run_sweep,
    sweep_from_dict,
)

__all__ = [
    "EvaluationSpec",
    "RunSpec",
    "SweepError",
    "SweepSpec",
    "SweepSummary",
    "execute_run",
    "load_sweep",
    "plan_runs",
    "run_name",
    "run_sweep",
    "sweep_from_dict",
    "write_report",
]


def __getattr__(name: str):
    if name == "write_report":
        from torchrl_gdq.bench.report import write_report

        return write_report
    raise AttributeError(f"module 'torchrl_gdq.bench' has no attribute {name!r}")
