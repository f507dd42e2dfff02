"""``write_report``: every table and plot of one or several results folders, from their data.

A folder is either a sweep's results folder (``runs/bench/<protocol>``; the report goes to its
``report/`` folder) or a contribution folder (``docs/results/<protocol>-<machine>``, see
:mod:`torchrl_gdq.bench.contribution`; the report is remade in the folder itself). Several
folders of one protocol merge into one report: with the protocol's ``machines: separate`` each
machine has its own rows (``4 (2core)``), with ``machines: pooled`` its runs are pooled.
Folders of cooperative-navigation runs get the coop-nav report
(:mod:`torchrl_gdq.bench.coop_nav_report`; one folder per backend), the others the navigation
report (:mod:`torchrl_gdq.bench.navigation_report`). Every statistic comes from
:mod:`torchrl_gdq.bench.stats` (rliable), seeded: the same data always give the same tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from torchrl_gdq.bench.contribution import (
    MANIFEST,
    ContributionError,
    is_contribution,
    repo_path,
)
from torchrl_gdq.bench.coop_nav_report import write_coop_nav_report
from torchrl_gdq.bench.navigation_report import write_navigation_report
from torchrl_gdq.bench.results import ReportOptions, backend_of, load_results, task_of

__all__ = ["ReportOptions", "load_folders", "write_report"]


def _protocol(folder: Path) -> dict[str, Any]:
    path = folder / "sweep.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}


def load_folders(folders: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The finished runs of ``folders``, each with its ``"machine_label"`` (the contribution's
    machine, else the folder's name) and its ``"task"`` (robot count or backend, with
    ``@<machine>`` where one protocol's folders are kept apart per machine).

    Raises:
        FileNotFoundError: a folder holds no finished run.
        ContributionError: folders of one protocol ran different versions of it, or
            navigation folders of different protocols were given together.
    """
    import json

    dirs = [Path(f) for f in folders]
    runs, protocols = [], {}
    for d in dirs:
        found = load_results(d)
        if not found:
            raise FileNotFoundError(f"{d} holds no finished run (no */result.json)")
        info = _protocol(d)
        label = json.loads((d / MANIFEST).read_text())["machine"] if is_contribution(d) else d.name
        name = str(info.get("name", d.name))
        protocols.setdefault(name, []).append((d, info))
        for r in found:
            r["machine_label"], r["protocol"] = label, name
        runs += found
    for name, entries in protocols.items():
        hashes = {str(info.get("protocol_sha256", "")) for _, info in entries}
        if len(hashes) > 1:
            where = ", ".join(str(d) for d, _ in entries)
            raise ContributionError(f"{where}: different versions of protocol {name!r} "
                                    "(their sha256 differ); merge only runs of one version")  # fmt: skip
    coop = all(r.get("env") == "coop_nav" for r in runs)
    if not coop and len(protocols) > 1:
        raise ContributionError(f"navigation folders of several protocols {sorted(protocols)}: "
                                "report one protocol at a time")  # fmt: skip
    for r in runs:
        entries = protocols[r["protocol"]]
        separate = len(entries) > 1 and entries[0][1].get("machines", "separate") == "separate"
        r["task"] = (backend_of(r) if coop else task_of(r)) + (
            f"@{r['machine_label']}" if separate else ""
        )
    return runs


def write_report(
    folders: str | Path | Sequence[str | Path],
    out_dir: str | Path | None = None,
    reps: int = 2000,
    seed: int = 0,
    eval_map: str | None = None,
    reference: str = "gdq",
    curve_x: str = "frames",
    command: str | None = None,
    plots: bool = True,
) -> dict[str, Path]:
    """Write the report of one or several results folders (see the module docstring).

    Args:
        folders: sweep results folders or contribution folders.
        out_dir: where the files go (default: the one contribution folder itself, or a sweep
            folder's ``report/``; required for several folders).
        reps, seed, eval_map, reference, curve_x, plots: see :class:`ReportOptions`.
        command: the command line recorded in ``report.md`` (default: the ``torchrl-gdq
            report`` command of these folders).

    Returns:
        name -> path of every file written.
    """
    dirs = [Path(folders)] if isinstance(folders, (str, Path)) else [Path(f) for f in folders]
    if not dirs:
        raise ValueError("write_report needs at least one results folder")
    if out_dir is None:
        if len(dirs) > 1:
            raise ContributionError(f"{len(dirs)} folders merge into one report: give out_dir")
        out_dir = dirs[0] if is_contribution(dirs[0]) else dirs[0] / "report"
    options = ReportOptions(reps, seed, eval_map, reference, curve_x, plots)
    if command is None:
        command = "torchrl-gdq report " + " ".join(repo_path(d) for d in dirs)
        command += f" --reps {reps}" if reps != 2000 else ""
        command += f" --x {curve_x}" if curve_x != "frames" else ""
    runs = load_folders(dirs)
    write = (write_coop_nav_report if all(r.get("env") == "coop_nav" for r in runs)
             else write_navigation_report)  # fmt: skip
    return write(runs, dirs, Path(out_dir), options, command)
