"""Run outputs: ``metrics.csv`` / ``eval.csv`` (always), torchrl loggers, learning-curve plots."""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

from torchrl_gdq.train.checkpoint import write_durably
from torchrl_gdq.train.config import TrainConfig, config_to_dict

__all__ = ["RunLogger", "plot_learning_curve", "plot_diagnostics"]


def _step(line: str) -> float:
    """The step of a torchrl CSV logger line ``step,value`` (inf for a malformed line)."""
    try:
        step, value = line.split(",")
        float(value)
        return float(step)
    except ValueError:
        return math.inf


def _write_csv(path: Path, rows: list[dict[str, float]]) -> None:
    if not rows:
        return
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    write_durably(path, text.getvalue().encode())


class RunLogger:
    """Writes every logged row to ``metrics.csv`` (training) or ``eval.csv`` (evaluation), and
    forwards scalars to the torchrl loggers named in ``cfg.logging.backends``.

    The CSV files are rewritten from the run's history, so a resumed run never duplicates rows.
    :meth:`finish` draws ``learning_curve.png`` and ``diagnostics.png``.

    Args:
        cfg: the run's config (``logging.backends``, ``logging.wandb_*``).
        run_dir: the run folder.

    Examples:
        >>> import tempfile, pathlib
        >>> from torchrl_gdq.train import load_config
        >>> run = pathlib.Path(tempfile.mkdtemp())
        >>> logger = RunLogger(load_config(overrides=["logging.backends=[]"]), run)
        >>> logger.log({"frames": 128.0, "train/success": 12.5}, step=128)
        >>> logger.log({"frames": 128.0, "eval/success": 25.0}, step=128, eval=True)
        >>> (run / "metrics.csv").read_text().splitlines()
        ['frames,train/success', '128.0,12.5']
        >>> logger.finish()
        >>> sorted(p.name for p in run.iterdir())
        ['diagnostics.png', 'eval.csv', 'learning_curve.png', 'metrics.csv']
    """

    def __init__(self, cfg: TrainConfig, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.rows: list[dict[str, float]] = []
        self.eval_rows: list[dict[str, float]] = []
        self.backends = [_make_backend(name, cfg, run_dir) for name in cfg.logging.backends]

    def restore(
        self, rows: list[dict[str, float]], eval_rows: list[dict[str, float]], frames: int
    ) -> None:
        """Take over the rows of a run resumed at ``frames``: ``metrics.csv`` and ``eval.csv``
        are rewritten from them, and the torchrl CSV logger's files are cut back to the steps
        up to ``frames`` (each replaced atomically), so no row is logged twice."""
        self.rows, self.eval_rows = list(rows), list(eval_rows)
        _write_csv(self.run_dir / "metrics.csv", self.rows)
        _write_csv(self.run_dir / "eval.csv", self.eval_rows)
        for path in sorted((self.run_dir / "torchrl_csv" / "scalars").rglob("*.csv")):
            kept = [
                line
                for line in path.read_text().splitlines(keepends=True)
                if line.endswith("\n") and _step(line) <= frames
            ]
            write_durably(path, "".join(kept).encode())

    def log(self, row: dict[str, float], step: int, eval: bool = False) -> None:
        """Append ``row`` to ``metrics.csv`` (``eval.csv`` if ``eval``) and send its finite
        scalars to the backends at ``step``."""
        (self.eval_rows if eval else self.rows).append(row)
        _write_csv(
            self.run_dir / ("eval.csv" if eval else "metrics.csv"),
            self.eval_rows if eval else self.rows,
        )
        for backend in self.backends:
            for key, value in row.items():
                if key != "frames" and isinstance(value, (int, float)) and math.isfinite(value):
                    backend.log_scalar(key, value, step=step)

    def finish(self) -> None:
        """Draw the plots and close the backends (wandb's ``finish``)."""
        if self.rows:
            plot_learning_curve(self.rows, self.run_dir / "learning_curve.png")
            plot_diagnostics(self.rows, self.run_dir / "diagnostics.png")
        for backend in self.backends:
            experiment = getattr(backend, "experiment", None)
            if hasattr(experiment, "finish"):
                experiment.finish()


def _make_backend(name: str, cfg: TrainConfig, run_dir: Path) -> Any:
    if name == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name="torchrl_csv", log_dir=str(run_dir))
    if name == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir))
    if name == "wandb":
        from torchrl.record.loggers import WandbLogger

        os.environ.setdefault("WANDB_MODE", cfg.logging.wandb_mode)
        logger = WandbLogger(
            exp_name=run_dir.name,
            save_dir=str(run_dir),
            project=cfg.logging.wandb_project,
            offline=cfg.logging.wandb_mode != "online",
            log_env_packages=False,
        )
        logger.log_hparams(config_to_dict(cfg))
        return logger
    raise ValueError(f"unknown logging backend {name!r}: expected csv, wandb or tensorboard")


def _series(rows: list[dict[str, float]], key: str) -> tuple[list[float], list[float]]:
    pairs = [(r["frames"], r[key]) for r in rows if key in r and math.isfinite(r[key])]
    return [p[0] for p in pairs], [p[1] for p in pairs]


def plot_learning_curve(rows: list[dict[str, float]], path: Path) -> None:
    """Success and collision rate (last 100 epochs per robot) against frames.

    Args:
        rows: the training rows (``frames``, ``train/success``, ``train/collision``).
        path: the PNG to write.

    Examples:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "learning_curve.png"
        >>> rows = [{"frames": 1e4 * k, "train/success": 10.0 * k, "train/collision": 90.0 - 10 * k}
        ...         for k in range(5)]
        >>> plot_learning_curve(rows, path)
        >>> path.read_bytes()[:4]
        b'\\x89PNG'
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for key, label in (("train/success", "success %"), ("train/collision", "collision %")):
        x, y = _series(rows, key)
        ax.plot(x, y, label=label)
    ax.set_xlabel("env steps (all envs)")
    ax.set_ylabel("% of the last 100 epochs per robot")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


_DIAGNOSTICS = (
    (
        "values",
        (
            "loss/agent_value_mean",
            "loss/global_value_mean",
            "loss/next_global_value_mean",
            "loss/target_mean",
        ),
    ),
    ("|td|", ("loss/td_abs_mean", "loss/global_td_abs_mean")),
    ("loss", ("loss/loss", "loss/loss_agents", "loss/loss_global")),
    ("terminal share", ("loss/terminal_fraction",)),
)


def plot_diagnostics(rows: list[dict[str, float]], path: Path) -> None:
    """The values that reveal a collapse (V, V_G, targets, TD errors), one panel each.

    Reads the ``loss/*`` diagnostics of the training rows (whichever the algorithm's loss
    writes: ``agent_value_mean``, ``global_value_mean``, ``td_abs_mean``, ...).

    Examples:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "diagnostics.png"
        >>> rows = [{"frames": 1e4 * k, "loss/agent_value_mean": 0.5 * k, "loss/loss_agents": 1 / (k + 1)}
        ...         for k in range(5)]
        >>> plot_diagnostics(rows, path)
        >>> path.exists()
        True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(_DIAGNOSTICS), figsize=(4 * len(_DIAGNOSTICS), 3))
    for ax, (title, keys) in zip(axes, _DIAGNOSTICS, strict=True):
        for key in keys:
            x, y = _series(rows, key)
            if x:
                ax.plot(x, y, label=key.split("/", 1)[1])
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
