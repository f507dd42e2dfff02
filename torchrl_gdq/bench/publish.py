"""Publishing a finished sweep as a contribution folder, with its report, and checking it.

The folder's format and its check are :mod:`torchrl_gdq.bench.contribution`'s; the report is
:mod:`torchrl_gdq.bench.report`'s (the ``bench`` extra).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from torchrl_gdq.bench.contribution import (
    MANIFEST,
    RUN_FILES,
    ContributionError,
    check_contribution,
    default_machine,
    manifest_of,
    write_index,
)
from torchrl_gdq.bench.report import write_report

__all__ = ["publish", "publish_and_check"]


def publish(
    results_dir: str | Path, root: str | Path, machine: str | None = None, reps: int = 2000
) -> Path:
    """Copy a sweep's raw data into the contribution folder ``root/<protocol>-<machine>``, make
    its report and refresh ``root/index.md``.

    Copies ``sweep.yaml`` and each finished run's ``result.json`` and ``metrics.csv`` (never a
    checkpoint) and writes ``manifest.json``; a run folder already there is replaced. Whether
    the folder is fit to commit is :func:`~torchrl_gdq.bench.contribution.check_contribution`'s to say.

    Returns:
        the contribution folder.
    """
    results_dir = Path(results_dir)
    machine = machine or default_machine()
    if not machine or any(not (c.isalnum() or c in "-_.") for c in machine):
        raise ContributionError(f"machine label {machine!r}: use letters, digits, '-', '_', '.'")
    manifest = manifest_of(results_dir, machine)
    dest = Path(root) / f"{manifest['protocol']}-{machine}"
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(results_dir / "sweep.yaml", dest / "sweep.yaml")
    for name in manifest["runs"]:
        run = dest / name
        if run.is_dir():
            shutil.rmtree(run)
        run.mkdir()
        for f in RUN_FILES:
            if (results_dir / name / f).is_file():
                shutil.copy2(results_dir / name / f, run / f)
    (dest / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    write_report(dest, reps=reps)
    write_index(root)
    return dest


def publish_and_check(
    results_dir: str | Path, root: str | Path, machine: str | None = None, reps: int = 2000
) -> int:
    """:func:`publish`, then print the folder and what :func:`~torchrl_gdq.bench.contribution.check_contribution` finds in it
    (on stderr). Returns 0 when it is fit to commit, else 1 (a command's exit status)."""
    dest = publish(results_dir, root, machine, reps)
    problems = check_contribution(dest)
    print(f"published to {dest}" + ("" if problems else ": fit to commit (git add it)"))
    for problem in problems:
        print(f"  not publishable: {problem}", file=sys.stderr)
    return 1 if problems else 0
