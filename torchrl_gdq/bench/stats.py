"""Statistics over seeds, by ``rliable`` (Agarwal et al., 2021).

Scores are arranged as rliable expects: a matrix ``[num_runs, num_tasks]`` per algorithm (a
task here is one robot count N). The 95 % confidence intervals are the stratified bootstrap of
``rliable.library.get_interval_estimates`` (runs resampled within each task). The statistics
it bootstraps are rliable's, computed the same way without scipy's per-call overhead (about
1 ms a call, 20k-50k calls a report): the interquartile mean is ``rliable.metrics.aggregate_iqm``
(``scipy.stats.trim_mean(x, 0.25)``: the same partition and mean), the probability of
improvement ``rliable.metrics.probability_of_improvement`` (the Mann-Whitney U of each task as
the count of pairs X > Y plus half the ties, over the pairs; averaged over tasks).
``tests/test_bench.py`` checks both against rliable's on random scores with ties.

Every bootstrap is seeded (``seed``) and leaves numpy's global random state as it found it:
the same scores always give the same intervals.

Example:
    >>> import numpy as np
    >>> round(float(iqm(np.arange(1, 9))), 2)  # mean of 3, 4, 5, 6
    4.5
    >>> float(probability_of_improvement(np.array([5, 6, 7]), np.array([1, 2, 3]))[0])
    1.0
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence

import numpy as np

try:  # the ``bench`` extra; importing this module without it is an ImportError that says so
    from rliable import library as _library
    from rliable import metrics as _metrics
except ImportError as _err:
    raise ImportError(
        f"torchrl_gdq.bench.stats needs rliable: pip install -e '.[bench]' ({_err})"
    ) from _err
except TypeError as _err:  # arch < 8 (which rliable 1.2 pins) does not load with pandas >= 3
    raise ImportError(
        "rliable is installed but does not import: its dependency arch fails with this pandas "
        f"({_err}); pip install 'pandas<3'"
    ) from _err

__all__ = [
    "mean_std",
    "iqm",
    "as_matrix",
    "interval_estimates",
    "iqm_with_ci",
    "probability_of_improvement",
    "mean_difference",
    "paired_difference",
    "iqm_by_task",
    "poi_by_task",
]


def _rliable():
    return _library, _metrics


def _iqm(scores) -> float:
    """``rliable.metrics.aggregate_iqm``: the 25 % trimmed mean of every score (``trim_mean``'s
    partition, so the same float)."""
    a = np.asarray(scores, dtype=float).ravel()
    if a.size == 0:
        return float("nan")
    low = int(0.25 * a.size)
    high = a.size - low
    return np.mean(np.partition(a, (low, high - 1))[low:high])


def _poi(x: np.ndarray, y: np.ndarray) -> float:
    """``rliable.metrics.probability_of_improvement`` of ``[runs_x, tasks]`` over
    ``[runs_y, tasks]``: per task, U / (runs_x runs_y) with U the pairs X > Y plus half the
    ties (Mann-Whitney's U, exactly); the mean over tasks."""
    per_task = []
    for j in range(x.shape[1]):
        a, b = x[:, j, None], y[None, :, j]
        if np.isnan(a).any() or np.isnan(b).any():
            per_task.append(float("nan"))
            continue
        u = np.count_nonzero(a > b) + 0.5 * np.count_nonzero(a == b)
        per_task.append(u / (x.shape[0] * y.shape[0]))
    return np.mean(per_task)


def as_matrix(scores) -> np.ndarray:
    """``[runs]`` -> ``[runs, 1]`` (one task); ``[runs, tasks]`` is returned as float."""
    a = np.asarray(scores, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"scores must be [runs] or [runs, tasks], got shape {a.shape}")
    return a


def mean_std(values) -> tuple[float, float, int]:
    """Mean, sample standard deviation (ddof=1; NaN for fewer than 2) and count, ignoring NaN."""
    a = np.asarray(values, dtype=float).ravel()
    a = a[np.isfinite(a)]
    if a.size == 0:
        return float("nan"), float("nan"), 0
    std = float(np.std(a, ddof=1)) if a.size > 1 else float("nan")
    return float(np.mean(a)), std, int(a.size)


def iqm(scores) -> float:
    """Interquartile mean over all runs and tasks (``rliable.metrics.aggregate_iqm``)."""
    _, metrics = _rliable()
    return float(metrics.aggregate_iqm(as_matrix(scores)))


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[np.random.RandomState]:
    # rliable's independent-samples bootstrap draws from numpy's global generator
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield np.random.RandomState(seed)
    finally:
        np.random.set_state(saved)


def interval_estimates(
    score_dict: Mapping[str, object],
    func: Callable[..., np.ndarray],
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``rliable.library.get_interval_estimates`` (stratified bootstrap, percentile CIs).

    Args:
        score_dict: name -> ``[runs, tasks]`` matrix, or name -> ``(x, y)`` pair of matrices
            for a two-sample statistic such as the probability of improvement.
        func: aggregate returning a 1-D array (called on resampled data).

    Returns:
        ``(points, intervals)``: name -> point estimate, name -> ``[2, ...]`` (low, high).
    """
    library, _ = _rliable()
    data = {
        k: [as_matrix(x) for x in v] if isinstance(v, (tuple, list)) else as_matrix(v)
        for k, v in score_dict.items()
    }
    with _seeded(seed) as rs, warnings.catch_warnings():
        # arch deprecates the RandomState that rliable hands it; it still honours it
        warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
        return library.get_interval_estimates(
            data, func, reps=reps, confidence_interval_size=confidence, random_state=rs
        )


def iqm_with_ci(
    scores, reps: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """``(IQM, low, high)``: the IQM and its stratified-bootstrap confidence interval."""
    points, intervals = interval_estimates(
        {"x": scores},
        lambda x: np.array([_iqm(x)]),
        reps=reps,
        seed=seed,
        confidence=confidence,
    )
    lo, hi = intervals["x"][:, 0]
    return float(points["x"][0]), float(lo), float(hi)


def _two_sample(x, y, func, reps: int, seed: int, confidence: float) -> tuple[float, float, float]:
    """``(point, low, high)`` of ``func(X, Y) -> float`` with its independent-bootstrap CI."""
    points, intervals = interval_estimates(
        {"xy": (x, y)},
        lambda a, b: np.array([func(a, b)]),
        reps=reps,
        seed=seed,
        confidence=confidence,
    )
    lo, hi = intervals["xy"][:, 0]
    return float(points["xy"][0]), float(lo), float(hi)


def probability_of_improvement(
    x, y, reps: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """``(P(X > Y), low, high)``: rliable's probability of improvement of X over Y (averaged
    over tasks) and its stratified independent-bootstrap CI. Higher scores are better: negate
    both for a lower-is-better metric."""
    return _two_sample(x, y, _poi, reps, seed, confidence)


def mean_difference(
    x, y, reps: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """``(mean(X) - mean(Y), low, high)``: the difference of the means over all runs and tasks,
    with the runs of X and of Y resampled independently (the same bootstrap as above)."""
    return _two_sample(x, y, lambda a, b: a.mean() - b.mean(), reps, seed, confidence)


def paired_difference(
    x, y, reps: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """``(mean(X - Y), low, high)`` for paired runs: ``x[k]`` and ``y[k]`` share a seed (and, when
    they ran side by side, the machine's load), and the pairs' differences are resampled, so
    what a pair shares cancels. ``x`` and ``y``: ``[runs]`` or ``[runs, tasks]``, one shape."""
    a, b = as_matrix(x), as_matrix(y)
    if a.shape != b.shape:
        raise ValueError(f"paired scores need one shape, got {a.shape} and {b.shape}")
    points, intervals = interval_estimates(
        {"d": a - b}, lambda d: np.array([d.mean()]), reps=reps, seed=seed, confidence=confidence
    )
    lo, hi = intervals["d"][:, 0]
    return float(points["d"][0]), float(lo), float(hi)


def _columns(columns: Mapping[str, Sequence[float]]) -> tuple[list[str], np.ndarray | None]:
    """Finite values per task; a ``[runs, tasks]`` matrix when every task has as many runs."""
    names = list(columns)
    cols = [np.asarray(columns[k], dtype=float) for k in names]
    cols = [c[np.isfinite(c)] for c in cols]
    if cols and all(c.size == cols[0].size and c.size > 0 for c in cols):
        return names, np.stack(cols, axis=1)
    return names, None


def iqm_by_task(
    columns: Mapping[str, Sequence[float]], reps: int = 2000, seed: int = 0
) -> dict[str, tuple[float, float, float]]:
    """IQM and 95 % CI per task (``{task: scores over runs}``), plus ``"all"``: the IQM over
    every run and task (stratified by task) when there are several tasks with equal run counts.

    One rliable bootstrap covers every task when the run counts agree (each task is a stratum);
    otherwise each task is bootstrapped on its own and ``"all"`` is left out. NaN scores (a run
    whose evaluation ended no epoch) are dropped; a task with no finite score is NaN.
    """
    names, matrix = _columns(columns)
    out: dict[str, tuple[float, float, float]] = {}
    if matrix is not None:
        k = len(names)

        def func(m):
            per_task = [_iqm(m[:, [j]]) for j in range(k)]
            return np.array(per_task + ([_iqm(m)] if k > 1 else []))

        points, intervals = interval_estimates({"x": matrix}, func, reps=reps, seed=seed)
        p, ci = points["x"], intervals["x"]
        for j, name in enumerate([*names, "all"][: len(p)]):
            out[name] = (float(p[j]), float(ci[0, j]), float(ci[1, j]))
        return out
    for name in names:
        values = np.asarray(columns[name], dtype=float)
        values = values[np.isfinite(values)]
        nan = float("nan")
        out[name] = iqm_with_ci(values, reps, seed) if values.size else (nan, nan, nan)
    return out


def poi_by_task(
    x_columns: Mapping[str, Sequence[float]],
    y_columns: Mapping[str, Sequence[float]],
    reps: int = 2000,
    seed: int = 0,
    overall: bool = False,
) -> dict[str, tuple[float, float, float]]:
    """P(X > Y) and 95 % CI per task, and with ``overall`` also ``"all"`` (rliable's average
    over tasks) when both sides have equal run counts across tasks (X and Y may differ).

    ``overall`` costs a statistic over every task per bootstrap replication; it is off by
    default."""
    names = [k for k in x_columns if k in y_columns]
    _, mx = _columns({k: x_columns[k] for k in names})
    _, my = _columns({k: y_columns[k] for k in names})
    out: dict[str, tuple[float, float, float]] = {}
    if mx is not None and my is not None:
        k = len(names)

        def func(a, b):
            per_task = [_poi(a[:, [j]], b[:, [j]]) for j in range(k)]
            over = [_poi(a, b)] if overall and k > 1 else []
            return np.array(per_task + over)

        points, intervals = interval_estimates({"xy": (mx, my)}, func, reps=reps, seed=seed)
        p, ci = points["xy"], intervals["xy"]
        for j, name in enumerate([*names, "all"][: len(p)]):
            out[name] = (float(p[j]), float(ci[0, j]), float(ci[1, j]))
        return out
    nan = float("nan")
    for name in names:
        x = np.asarray(x_columns[name], dtype=float)
        y = np.asarray(y_columns[name], dtype=float)
        x, y = x[np.isfinite(x)], y[np.isfinite(y)]
        out[name] = (
            probability_of_improvement(x, y, reps, seed) if x.size and y.size else (nan,) * 3
        )
    return out
