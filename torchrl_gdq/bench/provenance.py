"""Where a run was made: the code's commit, the package versions and the machine."""

from __future__ import annotations

import os
import platform
import socket
from pathlib import Path
from typing import Any

__all__ = ["cpu_model", "git_commit", "gpu_model", "machine_info"]


def git_commit() -> str:
    """The commit of the torchrl_gdq checkout (``+dirty`` with local changes), or ``unknown``."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def gpu_model() -> str:
    """The first CUDA device's name, or ``none``."""
    import torch

    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"


def machine_info() -> dict[str, Any]:
    """The commit (:func:`git_commit`), host, CPU, GPU, cores, platform and the versions of
    Python, torch, torchrl and torchrl_gdq of this process."""
    from importlib.metadata import PackageNotFoundError, version

    import torch
    import torchrl

    try:
        ours = version("torchrl-gdq")
    except PackageNotFoundError:  # pragma: no cover
        ours = "unknown"
    return {
        "git": git_commit(),
        "host": socket.gethostname(),
        "cpu": cpu_model(),
        "gpu": gpu_model(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "torchrl_gdq": ours,
    }
