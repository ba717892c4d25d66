"""Aggregate statistics over tasks and seeds, as the ``rliable`` package computes them
(Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
NeurIPS 2021), in numpy.

rliable itself is not a dependency: it pulls in ``arch``, ``statsmodels`` and ``seaborn``. The
computations here follow its definitions:

* scores come per task: ``groups[t]`` is the 1-D array of task ``t``'s run scores (one per
  seed; tasks may have different numbers of runs);
* ``aggregate_mean``: the mean over tasks of each task's mean over runs;
  ``aggregate_median``: the median over tasks of those per-task means;
  ``aggregate_iqm``: the interquartile mean of all runs of all tasks together
  (``scipy.stats.trim_mean(scores, 0.25, axis=None)``: sort, drop ``floor(0.25 n)`` scores at each
  end, average the rest);
* ``probability_of_improvement(x, y)``: per task ``P(X > Y) + P(X = Y) / 2`` over all pairs of a
  run of x and a run of y (the Mann-Whitney U statistic over ``m n``), averaged over tasks;
* confidence intervals: **stratified bootstrap**, percentile method (rliable's
  ``get_interval_estimates`` with its default ``method="percentile"``): each replicate resamples
  the runs of every task with replacement, within that task (the number of runs per task is
  kept); for the probability of improvement the runs of x and of y are resampled independently
  (rliable's ``StratifiedIndependentBootstrap``). The interval is the ``(1 - size) / 2`` and
  ``(1 + size) / 2`` percentiles (numpy's linear interpolation) of the replicates.

Every function is deterministic given ``seed`` (``numpy.random.default_rng``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_REPS = 50_000  # rliable's default number of bootstrap replicates
TRIM = 0.25  # interquartile mean: 25% cut at each end

Groups = Sequence[Sequence[float] | np.ndarray]


@dataclass(frozen=True)
class Interval:
    """A point estimate with its confidence interval ``[low, high]``."""

    point: float
    low: float
    high: float

    def as_list(self) -> list[float]:
        return [self.point, self.low, self.high]


def _as_groups(groups: Groups, what: str = "scores") -> list[np.ndarray]:
    out = [np.asarray(g, dtype=np.float64).reshape(-1) for g in groups]
    if not out or any(len(g) == 0 for g in out):
        raise ValueError(f"{what}: every task needs at least one run score (got {len(out)} tasks)")
    if any(not np.all(np.isfinite(g)) for g in out):
        raise ValueError(f"{what}: scores must be finite")
    return out


def trimmed_mean(scores: Sequence[float] | np.ndarray, cut: float = TRIM) -> float:
    """``scipy.stats.trim_mean(scores, cut, axis=None)``: the mean after dropping
    ``floor(cut * n)`` of the sorted scores at each end."""
    x = np.sort(np.asarray(scores, dtype=np.float64).reshape(-1))
    if x.size == 0:
        raise ValueError("trimmed_mean of no scores")
    k = int(cut * x.size)
    return float(x[k : x.size - k].mean())


def iqm(scores: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean of a flat array of scores."""
    return trimmed_mean(scores, TRIM)


# --- the aggregates, vectorised over bootstrap replicates: each takes per-task arrays [R, n_t]
def _mean_of_task_means(samples: list[np.ndarray]) -> np.ndarray:
    return np.stack([s.mean(axis=1) for s in samples], axis=1).mean(axis=1)


def _median_of_task_means(samples: list[np.ndarray]) -> np.ndarray:
    return np.median(np.stack([s.mean(axis=1) for s in samples], axis=1), axis=1)


def _iqm_of_all(samples: list[np.ndarray]) -> np.ndarray:
    x = np.sort(np.concatenate(samples, axis=1), axis=1)
    n = x.shape[1]
    k = int(TRIM * n)
    return x[:, k : n - k].mean(axis=1)


AGGREGATES: dict[str, Callable[[list[np.ndarray]], np.ndarray]] = {
    "mean": _mean_of_task_means,
    "median": _median_of_task_means,
    "iqm": _iqm_of_all,
}


def aggregate_mean(groups: Groups) -> float:
    """Mean over tasks of the per-task mean over runs."""
    return float(_mean_of_task_means([g[None, :] for g in _as_groups(groups)])[0])


def aggregate_median(groups: Groups) -> float:
    """Median over tasks of the per-task mean over runs."""
    return float(_median_of_task_means([g[None, :] for g in _as_groups(groups)])[0])


def aggregate_iqm(groups: Groups) -> float:
    """Interquartile mean of every run score of every task."""
    return float(_iqm_of_all([g[None, :] for g in _as_groups(groups)])[0])


def _resample(groups: list[np.ndarray], reps: int, rng: np.random.Generator) -> list[np.ndarray]:
    """One stratified bootstrap: per task [reps, n_t] scores drawn with replacement from its runs."""
    return [g[rng.integers(0, g.size, size=(reps, g.size))] for g in groups]


def _percentiles(values: np.ndarray, size: float) -> tuple[float, float]:
    lo, hi = np.percentile(values, [100 * (1 - size) / 2, 100 * (1 + size) / 2])
    return float(lo), float(hi)


def _check_args(reps: int, size: float) -> None:
    if not (isinstance(reps, int) and reps >= 1):
        raise ValueError(f"reps={reps!r} is invalid; allowed: an integer >= 1")
    if not 0 < size < 1:
        raise ValueError(f"size={size!r} is invalid; allowed: a number in (0, 1)")


def bootstrap_aggregates(
    groups: Groups,
    reps: int = DEFAULT_REPS,
    seed: int = 0,
    size: float = 0.95,
    names: Sequence[str] = ("mean", "median", "iqm"),
) -> dict[str, Interval]:
    """Each aggregate of ``names`` (``AGGREGATES``) with its stratified-bootstrap percentile
    interval; one set of ``reps`` replicates serves every aggregate."""
    _check_args(reps, size)
    gs = _as_groups(groups)
    unknown = [n for n in names if n not in AGGREGATES]
    if unknown:
        raise ValueError(f"unknown aggregate(s) {unknown}; allowed: {', '.join(AGGREGATES)}")
    samples = _resample(gs, reps, np.random.default_rng(seed))
    out = {}
    for name in names:
        fn = AGGREGATES[name]
        point = float(fn([g[None, :] for g in gs])[0])
        out[name] = Interval(point, *_percentiles(fn(samples), size))
    return out


def _poi(xs: list[np.ndarray], ys: list[np.ndarray]) -> np.ndarray:
    """Probability of improvement of x over y per replicate: arrays [R, m_t] and [R, n_t]."""
    per_task = []
    for x, y in zip(xs, ys):
        d = x[:, :, None] - y[:, None, :]  # [R, m, n]
        per_task.append((d > 0).mean(axis=(1, 2)) + 0.5 * (d == 0).mean(axis=(1, 2)))
    return np.stack(per_task, axis=1).mean(axis=1)


def probability_of_improvement(x: Groups, y: Groups) -> float:
    """``P(X > Y)`` (ties count half) per task, averaged over tasks; ``x[t]`` and ``y[t]`` are the
    run scores of the two methods on the same task ``t``."""
    xs, ys = _as_groups(x, "x"), _as_groups(y, "y")
    if len(xs) != len(ys):
        raise ValueError(f"x has {len(xs)} tasks, y has {len(ys)}; they must be the same tasks")
    return float(_poi([g[None, :] for g in xs], [g[None, :] for g in ys])[0])


def probability_of_improvement_interval(
    x: Groups, y: Groups, reps: int = DEFAULT_REPS, seed: int = 0, size: float = 0.95
) -> Interval:
    """``probability_of_improvement(x, y)`` with its stratified independent bootstrap interval
    (the runs of x and of y are resampled separately within each task)."""
    _check_args(reps, size)
    point = probability_of_improvement(x, y)
    rng = np.random.default_rng(seed)
    xs = _resample(_as_groups(x, "x"), reps, rng)
    ys = _resample(_as_groups(y, "y"), reps, rng)
    return Interval(point, *_percentiles(_poi(xs, ys), size))


def mean_std(values: Sequence[float] | np.ndarray) -> tuple[float, float | None]:
    """Mean and sample standard deviation (ddof=1; None for a single value)."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("mean_std of no values")
    return float(v.mean()), (float(v.std(ddof=1)) if v.size > 1 else None)
