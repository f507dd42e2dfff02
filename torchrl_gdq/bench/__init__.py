"""Benchmarks: multi-seed sweeps (local processes or Ray), rliable statistics, reports.

- :mod:`torchrl_gdq.bench.sweep`: :func:`run_sweep` over algorithms x robot counts x seeds x
  maps from one YAML file, resumable, each run ending with a greedy unseen-map evaluation.
- :mod:`torchrl_gdq.bench.stats`: mean ± std, IQM with stratified-bootstrap CIs and the
  probability of improvement, all computed by ``rliable``.
- :mod:`torchrl_gdq.bench.report`: marl-eval JSON, CSV, the paper's Table I and plots.

``stats`` and ``report`` need the ``bench`` extra (``pip install -e '.[bench]'``); they are
imported on first use so that the sweep runs without it.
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
