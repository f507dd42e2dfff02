"""Contributed results: one folder per protocol x machine, its manifest, its check, the index.

A contribution folder, ``docs/results/<protocol>-<machine>/``, is the unit of contribution:

- ``manifest.json``: the protocol's name, file and sha256 (of what it runs), the package
  version and the one clean commit every run was made from, the torch and torchrl versions,
  the machine (CPU, GPU, cores), the seeds, the budget per run and the measured cost
  (:func:`manifest_of`);
- ``sweep.yaml``: the resolved protocol, as the sweep wrote it;
- ``<run>/result.json`` and ``<run>/metrics.csv`` for every run the protocol plans: the final
  greedy evaluation, the end-of-training metrics and the learning curve (no checkpoints);
- the report made from these alone: ``report.md``, ``marl_eval.json``, ``results.csv``,
  ``summary.csv``, ``poi.csv`` and the PNG plots (``torchrl-gdq report DIR`` remakes them).

:func:`~torchrl_gdq.bench.publish.publish` makes one from a finished sweep's results folder,
:func:`check_contribution` names what makes a folder unfit to publish (a dirty commit, a missing seed or file, a protocol
that changed since the runs), and :func:`write_index` lists the folders of ``docs/results``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import yaml

from torchrl_gdq.bench.protocol import (
    REPO,
    SweepError,
    load_sweep,
    plan_runs,
    protocol_sha256,
    repo_path,
    run_grid,
    run_name,
    sweep_from_dict,
)
from torchrl_gdq.bench.provenance import gpu_model
from torchrl_gdq.bench.run import RESULT_FILE, run_wall_time_s

__all__ = [
    "INDEX",
    "MANIFEST",
    "ContributionError",
    "check_contribution",
    "default_machine",
    "is_contribution",
    "manifest_of",
    "repo_path",
    "write_index",
]

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1
INDEX = "index.md"
RUN_FILES = (RESULT_FILE, "metrics.csv")  # the raw data of one run
REPORT_FILES = ("report.md", "marl_eval.json", "results.csv", "summary.csv")
MANIFEST_KEYS = ("format", "protocol", "protocol_file", "protocol_sha256", "overrides",
                 "machines", "machine", "commit", "torchrl_gdq", "torch", "torchrl", "python",
                 "hardware", "seeds", "runs", "budget_per_run", "cost")  # fmt: skip


class ContributionError(ValueError):
    """A contribution folder that cannot be published or merged (the message says why)."""


def is_contribution(folder: str | Path) -> bool:
    """Whether ``folder`` is a contribution folder (it holds a ``manifest.json``)."""
    return (Path(folder) / MANIFEST).is_file()


def _find(relative: str) -> Path | None:
    for root in (REPO, Path.cwd()):
        if (root / relative).is_file():
            return root / relative
    return None


def default_machine() -> str:
    """A machine's label for a folder name: ``<cores>core``, with ``-<gpu>`` under CUDA.

    Example:
        >>> default_machine().endswith("core") or "-" in default_machine()
        True
    """
    gpu = gpu_model()
    label = f"{os.cpu_count()}core"
    if gpu != "none":
        label += "-" + "".join(c for c in gpu.split()[-1].lower() if c.isalnum())
    return label


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def _sweep_of(folder: Path) -> Any:
    path = folder / "sweep.yaml"
    if not path.is_file():
        raise ContributionError(f"{folder} has no sweep.yaml: is it a sweep's results folder?")
    return sweep_from_dict(yaml.safe_load(path.read_text()) or {})


def manifest_of(results_dir: str | Path, machine: str) -> dict[str, Any]:
    """The manifest of a sweep's results folder: what :func:`check_contribution` reads.

    The provenance comes from the runs' own ``result.json`` (each records the commit, the
    versions and the machine it ran on); ``cost`` is measured: the sum of the runs' training
    times, and the sum and the largest of their wall times (of every attempt: a continued run
    counts at least its whole training time).
    """
    results_dir = Path(results_dir)
    sweep = _sweep_of(results_dir)
    names = [r.name for r in plan_runs(sweep, results_dir)]
    results = [_read_json(results_dir / n / RESULT_FILE) for n in names
               if (results_dir / n / RESULT_FILE).is_file()]  # fmt: skip
    if not results:
        raise ContributionError(f"{results_dir} holds no finished run of {sweep.name}")

    def one(key: str) -> Any:
        values = sorted({str(r["machine"].get(key)) for r in results})
        return values[0] if len(values) == 1 else values

    cfgs = [r["config"] for r in results]
    walls = [run_wall_time_s(r) for r in results]
    return {
        "format": MANIFEST_FORMAT,
        "protocol": sweep.name,
        "protocol_file": repo_path(sweep.protocol_file) if sweep.protocol_file else "",
        "protocol_sha256": sweep.protocol_sha256,
        "overrides": list(sweep.overrides),
        "machines": sweep.machines,
        "machine": machine,
        "commit": one("git"),
        "torchrl_gdq": one("torchrl_gdq"),
        "torch": one("torch"),
        "torchrl": one("torchrl"),
        "python": one("python"),
        "hardware": {
            "cpu": one("cpu"),
            "gpu": one("gpu"),
            "cores": one("cores"),
            "device": sorted({str(c.get("device")) for c in cfgs}),
            "platform": one("platform"),
        },  # fmt: skip
        "seeds": sorted({int(r["seed"]) for r in results}),
        "runs": [r["name"] for r in results],
        "budget_per_run": {
            "total_frames": sorted({c["total_frames"] for c in cfgs}),
            "time_budget_s": sorted({c["time_budget_s"] for c in cfgs}),
        },  # fmt: skip
        "cost": {
            "runs": len(results),
            "train_time_s": round(sum(r["train_time_s"] for r in results), 1),
            "wall_time_s": round(sum(walls), 1),
            "max_wall_time_s": round(max(walls), 1),
        },
    }


def check_contribution(folder: str | Path) -> list[str]:
    """What makes ``folder`` unfit to publish, one sentence each; empty when it is fit.

    Checked: the manifest and its keys; the protocol file exists and has the manifest's sha256
    (else the protocol changed since the runs); no overrides; one clean commit (no ``+dirty``)
    for every run, the manifest's; every run the protocol plans is there with its
    ``result.json`` and ``metrics.csv``, each the run its name says; the manifest's seeds;
    the report's files; no checkpoints; the folder's name ``<protocol>-<machine>``.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return [f"{folder} is not a folder"]
    if not is_contribution(folder):
        return [f"missing file {MANIFEST}: publish the results with "
                "`torchrl-gdq bench PROTOCOL --publish docs/results`"]  # fmt: skip
    try:
        manifest = _read_json(folder / MANIFEST)
    except json.JSONDecodeError as err:
        return [f"{MANIFEST} is not valid JSON: {err}"]
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        return [f"{MANIFEST} lacks {', '.join(missing)}: publish the folder again"]
    problems = []
    expected = f"{manifest['protocol']}-{manifest['machine']}"
    if folder.name != expected:
        problems.append(f"folder name {folder.name!r}: expected {expected!r} "
                        "(<protocol>-<machine>)")  # fmt: skip
    protocol = _find(manifest["protocol_file"]) if manifest["protocol_file"] else None
    if protocol is None:
        problems.append(f"protocol file {manifest['protocol_file']!r} not found in the repository")
    elif (today := protocol_sha256(protocol)) != manifest["protocol_sha256"]:
        problems.append(
            f"protocol hash mismatch: {manifest['protocol_file']} has sha256 {today[:12]}, the "
            f"runs were made with {manifest['protocol_sha256'][:12]} (what it runs changed "
            "since: rerun it)"
        )
    if manifest["overrides"] and _changes_protocol(protocol, manifest["overrides"]):
        problems.append(f"made with overrides {manifest['overrides']}: a contribution runs the "
                        "protocol as its file says")  # fmt: skip
    commit = manifest["commit"]
    if not isinstance(commit, str):
        problems.append(f"runs from several commits {commit}: one clean commit per contribution")
    elif commit.endswith("+dirty"):
        problems.append(f"dirty commit {commit}: the runs were made with uncommitted changes "
                        "(commit them, then rerun the protocol)")  # fmt: skip
    elif commit == "unknown" or len(commit) != 40:
        problems.append(f"commit {commit!r}: not a git commit (run from a git checkout)")
    if protocol is not None:
        problems += _check_runs(folder, protocol, manifest)
    for name in REPORT_FILES:
        if not (folder / name).is_file():
            problems.append(f"missing file {name}: make the report with `torchrl-gdq report "
                            f"{repo_path(folder)}`")  # fmt: skip
    ckpts = sorted(p.relative_to(folder).as_posix() for p in folder.glob("*/ckpt-*"))
    if ckpts:
        problems.append(f"checkpoints {ckpts[:3]}: a contribution holds no checkpoints")
    return problems


def _changes_protocol(protocol: Path | None, overrides: list[str]) -> bool:
    """Whether ``overrides`` change the sweep of the ``protocol`` file (True when unknown)."""
    if protocol is None:
        return True
    try:
        return bool(load_sweep(protocol, overrides).overrides)
    except SweepError:
        return True


def _check_runs(folder: Path, protocol: Path, manifest: dict[str, Any]) -> list[str]:
    """Every run the protocol's axes name is present, complete and of the manifest's commit.

    The runs are named from the protocol file's axes alone (with the manifest's overrides), not
    from configs resolved by today's code: a change of a default does not unpublish a folder,
    whose commit says which code made it."""
    data = yaml.safe_load(protocol.read_text()) or {}
    try:
        axes = sweep_from_dict(data, manifest["overrides"]).axes
    except SweepError as err:  # a key today's code does not know: name the runs anyway
        axes = {k: v if isinstance(v, list) else [v] for k, v in (data.get("axes") or {}).items()}
        if not axes:
            return [f"protocol {manifest['protocol_file']}: {err}"]
    planned = run_grid(axes)
    problems = []
    seeds = sorted({v["seed"] for v in planned})
    if manifest["seeds"] != seeds:
        problems.append(f"manifest seeds {manifest['seeds']}: the protocol has {seeds}")
    names = {run_name(**v) for v in planned}
    extra = sorted(p.parent.name for p in folder.glob(f"*/{RESULT_FILE}")
                   if p.parent.name not in names)  # fmt: skip
    if extra:
        problems.append(f"runs {extra} are not in the protocol")
    for values in planned:
        name = run_name(**values)
        run = folder / name
        if not (run / RESULT_FILE).is_file():
            problems.append(f"missing seed {values['seed']}: no {name}/{RESULT_FILE}")
            continue
        if not (run / "metrics.csv").is_file():
            problems.append(f"missing file {name}/metrics.csv (the learning curve)")
        result = _read_json(run / RESULT_FILE)
        got = {k: result.get(k) for k in values}
        if got != values:
            problems.append(f"{name}/{RESULT_FILE} holds the run {got}, expected {values}")
        git = result.get("machine", {}).get("git")
        if git != manifest["commit"]:
            problems.append(f"{name} was made from commit {git}, the manifest says "
                            f"{manifest['commit']}")  # fmt: skip
    return problems


def write_index(root: str | Path) -> Path:
    """Write ``root/index.md``: every contribution folder under ``root``, with its protocol,
    machine, code, runs and measured cost, linked to its report. Returns its path."""
    root = Path(root)
    lines = [
        "# Published results",
        "",
        "Generated by `torchrl-gdq report` from the folders below (one per protocol x machine); "
        "each links to its report.",
        "",
        "| Results | Protocol | Machine | Code | Runs (seeds) | Cost measured (wall, all runs) |",
        "|---|---|---|---|---|---|",
    ]
    descriptions = []
    for folder in sorted(p.parent for p in root.glob(f"*/{MANIFEST}")):
        m = _read_json(folder / MANIFEST)
        hw = m["hardware"]
        machine = f"{hw['cpu']}, {hw['cores']} cores, GPU {hw['gpu']}"
        cost = m["cost"]
        lines.append(
            f"| [{folder.name}]({folder.name}/report.md) | `{m['protocol_file']}` | {machine} | "
            f"torchrl_gdq {m['torchrl_gdq']}, `{str(m['commit'])[:12]}` | {cost['runs']} "
            f"({', '.join(map(str, m['seeds']))}) | {cost['wall_time_s']:.0f} s |"
        )
        description = str(_sweep_of(folder).description).strip()
        if description:
            descriptions += [f"- **{folder.name}**: {description}"]
    lines += ["", *descriptions, ""] if descriptions else [""]
    path = root / INDEX
    path.write_text("\n".join(lines))
    return path
