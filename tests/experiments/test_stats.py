"""vitas.experiments.stats against hand-computed values: the IQM, the aggregates over ragged
tasks, the stratified bootstrap's percentile intervals (known discrete distributions) and the
probability of improvement."""

from __future__ import annotations

import numpy as np
import pytest

from vitas.experiments.stats import (
    aggregate_iqm,
    aggregate_mean,
    aggregate_median,
    bootstrap_aggregates,
    iqm,
    mean_std,
    probability_of_improvement,
    probability_of_improvement_interval,
    trimmed_mean,
)

REPS = 20_000


def test_iqm_of_known_arrays():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5  # drop 2 each end: mean(3, 4, 5, 6)
    assert iqm([10, 0, 7, 3]) == 5.0  # sorted 0 3 7 10, drop 1 each end: mean(3, 7)
    assert iqm([4, 1, 100]) == 35.0  # n=3: floor(0.75) = 0 dropped, the plain mean
    assert iqm([0, 0, 0, 0, 0, 1, 1, 1, 1, 1]) == 0.5  # drop 2 each end: 0 0 0 1 1 1
    assert iqm([2.0]) == 2.0


def test_trimmed_mean_matches_scipy():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4, 5, 7, 10, 13, 60):
        x = rng.normal(size=n)
        assert trimmed_mean(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25, axis=None))


def test_aggregates_over_ragged_tasks():
    groups = [[0.5, 0.6, 0.7], [1.0, 1.0], [0.0, 0.2, 0.4, 0.6]]
    # per-task means 0.6, 1.0, 0.3
    assert aggregate_mean(groups) == pytest.approx((0.6 + 1.0 + 0.3) / 3)
    assert aggregate_median(groups) == pytest.approx(0.6)
    # all 9 runs sorted: 0 .2 .4 .5 .6 .6 .7 1 1; drop 2 each end: .4 .5 .6 .6 .7
    assert aggregate_iqm(groups) == pytest.approx((0.4 + 0.5 + 0.6 + 0.6 + 0.7) / 5)


def test_identical_scores_collapse_every_interval():
    out = bootstrap_aggregates([[0.3, 0.3, 0.3], [0.3, 0.3]], reps=500, seed=1)
    for iv in out.values():
        assert (iv.point, iv.low, iv.high) == pytest.approx((0.3, 0.3, 0.3))


def test_bootstrap_interval_of_a_known_distribution():
    """10 runs, five 0 and five 1: a replicate's mean is Binomial(10, 1/2) / 10; P(<= 0.1) =
    11/1024 ~ 0.011 and P(<= 0.2) = 56/1024 ~ 0.055, so the 2.5% percentile is 0.2 (the 97.5%
    one 0.8, by symmetry). The IQM keeps sorted positions 2..7: with k ones it is
    clip(k - 2, 0, 6) / 6, so its interval is [0, 1] around the point 0.5."""
    scores = [[0.0] * 5 + [1.0] * 5]
    out = bootstrap_aggregates(scores, reps=REPS, seed=0)
    assert (out["mean"].point, out["mean"].low, out["mean"].high) == pytest.approx((0.5, 0.2, 0.8))
    assert (out["iqm"].point, out["iqm"].low, out["iqm"].high) == pytest.approx((0.5, 0.0, 1.0))


def test_bootstrap_is_stratified_by_task():
    """Task A always 0.5, task B five 0 and five 1: resampling within each task keeps A's
    mean at 0.5, so the mean over tasks has the interval (0.5 + [0.2, 0.8]) / 2 = [0.35, 0.65].
    (Pooling the runs would let A's runs be drawn for B and widen nothing this cleanly.)"""
    out = bootstrap_aggregates([[0.5] * 10, [0.0] * 5 + [1.0] * 5], reps=REPS, seed=0)
    assert (out["mean"].low, out["mean"].high) == pytest.approx((0.35, 0.65))


def test_bootstrap_is_deterministic_given_the_seed():
    g = [np.random.default_rng(0).uniform(size=8), [0.2, 0.3, 0.35]]
    a = bootstrap_aggregates(g, reps=300, seed=7)
    assert a == bootstrap_aggregates(g, reps=300, seed=7)
    assert a != bootstrap_aggregates(g, reps=300, seed=8)


def test_probability_of_improvement_of_known_pairs():
    assert probability_of_improvement([[2, 3, 4]], [[0, 1]]) == 1.0  # all greater
    assert probability_of_improvement([[0, 1]], [[2, 3, 4]]) == 0.0
    assert probability_of_improvement([[1, 2, 3]], [[1, 2, 3]]) == 0.5  # identical
    assert probability_of_improvement([[0.4] * 3], [[0.4] * 5]) == 0.5  # all ties
    # (1,0)>, (1,2)<, (2,0)>, (2,2)= : (1 + 0 + 1 + 0.5) / 4
    assert probability_of_improvement([[1, 2]], [[0, 2]]) == 0.625
    # averaged over tasks: 1.0 and 0.625
    assert probability_of_improvement([[5], [1, 2]], [[0], [0, 2]]) == pytest.approx(0.8125)


def test_probability_of_improvement_interval():
    iv = probability_of_improvement_interval([[2, 3, 4]], [[0, 1]], reps=500, seed=0)
    assert (iv.point, iv.low, iv.high) == (1.0, 1.0, 1.0)
    iv = probability_of_improvement_interval([[0.4] * 3], [[0.4] * 3], reps=500, seed=0)
    assert (iv.point, iv.low, iv.high) == (0.5, 0.5, 0.5)
    # x always 1.0, y resampled from {0.9, 1.0, 0.8}: with k draws of 1.0 the estimate is
    # 1 - k/6; P(k=3) = 1/27 > 2.5%, so the interval is [0.5, 1.0] around 5/6
    iv = probability_of_improvement_interval([[1.0] * 3], [[0.9, 1.0, 0.8]], reps=REPS, seed=0)
    assert (iv.point, iv.low, iv.high) == pytest.approx((5 / 6, 0.5, 1.0))


def test_bad_input_is_a_value_error():
    with pytest.raises(ValueError, match="at least one run"):
        aggregate_mean([[0.5], []])
    with pytest.raises(ValueError, match="finite"):
        iqm_groups = [[0.5, float("nan")]]
        bootstrap_aggregates(iqm_groups, reps=10)
    with pytest.raises(ValueError, match="same tasks"):
        probability_of_improvement([[1], [2]], [[1]])
    with pytest.raises(ValueError, match="reps"):
        bootstrap_aggregates([[1.0]], reps=0)
    with pytest.raises(ValueError, match="unknown aggregate"):
        bootstrap_aggregates([[1.0]], reps=10, names=("mode",))


def test_mean_std_is_the_sample_std():
    assert mean_std([0.5, 0.6, 0.7]) == pytest.approx((0.6, 0.1))
    assert mean_std([0.4]) == (0.4, None)
