"""Exclusive run folders: one writer at a time, and a new run never lands on an old one.

A run folder is claimed by creating its ``LOCK`` file exclusively (a hard link of a complete
temporary file, so the lock is never seen half-written); the file holds the owner's pid and
host. A second writer gets a :class:`RunFolderError` naming the owner. A lock left by a process
that died (its pid no longer runs on this host) is taken over with a warning; a lock of another
host is never guessed at.
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import socket
import time
import warnings
from pathlib import Path

__all__ = ["RunFolderError", "RunFolder", "RUN_MARKERS", "default_run_name"]

LOCK = "LOCK"
# files that mean a folder already holds a run
RUN_MARKERS = ("config.yaml", "latest", "metrics.csv")


def default_run_name(cfg) -> str:
    """``cfg.logging.run_name``, or ``<algo>-<env>-n<robots>-s<seed>-<date>-<time>-<6 hex>``.

    The 24 random bits keep two runs started in the same second apart.

    Examples:
        >>> from torchrl_gdq.train import load_config
        >>> default_run_name(load_config(overrides=["logging.run_name=mine"]))
        'mine'
        >>> default_run_name(load_config()).startswith("gdq-navigation-n4-s0-")
        True
    """
    if cfg.logging.run_name:
        return cfg.logging.run_name
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return f"{cfg.algo.name}-{cfg.env.name}-n{cfg.env.n_robots}-s{cfg.seed}-{stamp}-{secrets.token_hex(3)}"


class RunFolderError(RuntimeError):
    """A run folder that cannot be used: in use by another process, already holding a run,
    or not writable. The message names the folder and the way out.

    Examples:
        >>> import tempfile
        >>> folder = RunFolder.claim(tempfile.mkdtemp(), new=True)
        >>> try:
        ...     RunFolder.claim(folder.path, new=True)
        ... except RunFolderError as err:
        ...     print("is in use by pid" in str(err))
        True
        >>> folder.release()
    """


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


class RunFolder:
    """The claim on one run folder; :meth:`release` gives it back."""

    def __init__(self, path: Path, token: str) -> None:
        self.path = path
        self.token = token

    @classmethod
    def claim(cls, path: str | Path, new: bool) -> RunFolder:
        """Claim ``path`` for this process (created if ``new``).

        Args:
            path: the run folder.
            new: a new run: the folder may exist only empty of runs (no ``config.yaml``,
                ``latest`` or ``metrics.csv``). ``False`` (resume): it must exist.

        Raises:
            RunFolderError: in use by a live process, holding a run while ``new``, or not
                writable.
        """
        path = Path(path)
        try:
            if new:
                path.mkdir(parents=True, exist_ok=True)
            token = cls._lock(path)
        except PermissionError as err:
            raise RunFolderError(
                f"run folder {path} is not writable ({err.strerror}): choose a writable "
                "logging.run_dir, or fix the folder's permissions"
            ) from err
        except FileNotFoundError as err:
            raise RunFolderError(f"run folder {path} does not exist") from err
        folder = cls(path, token)
        held = [m for m in RUN_MARKERS if (path / m).exists()]
        if new and held:
            folder.release()
            raise RunFolderError(
                f"run folder {path} already holds a run (it has {', '.join(held)}): continue it "
                f"with `torchrl-gdq resume {path}`, or choose another logging.run_name"
            )
        return folder

    @staticmethod
    def _lock(path: Path) -> str:
        token = secrets.token_hex(8)
        owner = {"pid": os.getpid(), "host": socket.gethostname(), "token": token,
                 "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}  # fmt: skip
        tmp = path / f".{LOCK}.{token}"
        tmp.write_text(json.dumps(owner))
        try:
            for attempt in range(2):
                try:
                    RunFolder._create_exclusive(tmp, path / LOCK)
                    return token
                except FileExistsError:
                    if attempt or not RunFolder._take_over_stale(path):
                        raise RunFolderError(RunFolder._in_use(path)) from None
        finally:
            tmp.unlink(missing_ok=True)
        raise AssertionError("unreachable")  # pragma: no cover

    @staticmethod
    def _create_exclusive(tmp: Path, lock: Path) -> None:
        """``lock`` as a hard link of the complete ``tmp`` (never seen half-written), or, where
        the file system has no hard links, created with ``O_EXCL`` and written."""
        try:
            os.link(tmp, lock)
        except FileExistsError:
            raise
        except OSError as err:
            if err.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
                raise
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            with os.fdopen(fd, "w") as f:
                f.write(tmp.read_text())

    @staticmethod
    def _owner(path: Path) -> dict:
        try:
            owner = json.loads((path / LOCK).read_text())
            return owner if isinstance(owner, dict) else {}
        except (OSError, ValueError):
            return {}

    @staticmethod
    def _take_over_stale(path: Path) -> bool:
        """Move aside a lock whose owner died on this host; True if it was stale."""
        owner = RunFolder._owner(path)
        pid = owner.get("pid")
        if owner.get("host") != socket.gethostname() or not isinstance(pid, int):
            return False
        if _pid_alive(pid):
            return False
        stale = path / f".{LOCK}.stale-{secrets.token_hex(4)}"
        try:
            os.rename(path / LOCK, stale)
        except FileNotFoundError:  # another process took it over first
            return True
        stale.unlink(missing_ok=True)
        warnings.warn(
            f"run folder {path}: took over the lock of pid {pid}, which no longer runs "
            f"(since {owner.get('since', '?')})",
            stacklevel=4,
        )
        return True

    @staticmethod
    def _in_use(path: Path) -> str:
        owner = RunFolder._owner(path)
        who = f"pid {owner.get('pid', '?')} on host {owner.get('host', '?')}"
        return (
            f"run folder {path} is in use by {who} (since {owner.get('since', '?')}; its "
            f"{LOCK} file): a second run cannot write there. Wait for it to end or choose "
            f"another logging.run_name; if that process is gone, delete {path / LOCK}"
        )

    def release(self) -> None:
        """Give the folder back (only if the lock is still this claim's)."""
        if self.token and self._owner(self.path).get("token") == self.token:
            (self.path / LOCK).unlink(missing_ok=True)
        self.token = ""
