"""Sampling uncertainty of rates over evaluation samples: intervals and paired comparisons.

Pure numpy and integer arithmetic, no models and no I/O. Every interval is in percent and
two-sided at 95% by default.

* ``wilson_interval``: the Wilson score interval of a binomial proportion (Wilson, 1927),
  for the 0/1 rates (pose success, collision-free, ...); it stays inside [0, 100] and
  keeps a sensible width at 0/n and n/n, where the normal approximation collapses to a point.
* ``bootstrap_interval``: the percentile bootstrap over samples of the mean of a per-sample
  fraction (the sigma coverage of a plan's steps), seeded, so the same values give the same bytes.
* ``paired_bootstrap`` and ``mcnemar_exact``: two configurations scored on the same samples,
  per-sample 0/1 outcomes ``a`` and ``b``: the difference of their rates in points with its
  bootstrap interval (pairs resampled together), and the exact two-sided McNemar test, a
  binomial test with p = 1/2 on the discordant pairs.

An interval over no samples is None (it is absent from a summary, and shown as ``-``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5% quantile
LEVEL = 0.95
_RESAMPLED_VALUES = 1 << 22  # values drawn per chunk of bootstrap resamples: memory stays near 32 MB

Interval = tuple[float, float]  # (low, high), percent


def wilson_interval(successes: float, n: int, z: float = Z95) -> Interval | None:
    """Wilson score interval of ``successes`` out of ``n`` trials, in percent; None when ``n`` is 0."""
    if n == 0:
        return None
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be within [0, n = {n}], got {successes}")
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # At 0/n and n/n one end is exactly 0 or 100; rounding would leave it a hair inside.
    low = 0.0 if successes == 0 else max(0.0, 100.0 * (centre - half))
    high = 100.0 if successes == n else min(100.0, 100.0 * (centre + half))
    return low, high


def binary_interval(outcomes: np.ndarray, z: float = Z95) -> Interval | None:
    """``wilson_interval`` of per-sample 0/1 outcomes (N,); a ``ValueError`` for any other value."""
    outcomes = np.asarray(outcomes, dtype=np.float64)
    if not np.isin(outcomes, (0.0, 1.0)).all():
        raise ValueError("a Wilson interval needs 0/1 outcomes; use bootstrap_interval for fractions")
    return wilson_interval(float(outcomes.sum()), len(outcomes), z)


def _bootstrap_means(values: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    """Means of ``n_boot`` resamples with replacement of values (N,) -> (n_boot,), seeded."""
    rng = np.random.default_rng(seed)
    chunk = max(1, _RESAMPLED_VALUES // len(values))
    means = [
        values[rng.integers(0, len(values), size=(min(chunk, n_boot - start), len(values)))].mean(axis=1)
        for start in range(0, n_boot, chunk)
    ]
    return np.concatenate(means)


def _percentiles(draws: np.ndarray, level: float) -> Interval:
    low, high = np.percentile(draws, [50.0 * (1 - level), 50.0 * (1 + level)])
    return float(low), float(high)


def bootstrap_interval(values: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = LEVEL) -> Interval | None:
    """Percentile bootstrap interval of 100 x the mean of per-sample values (N,) in [0, 1]; None when N is 0."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return None
    return _percentiles(100.0 * _bootstrap_means(values, n_boot, seed), level)


@dataclass(frozen=True)
class PairedDifference:
    """Rate of ``a`` minus rate of ``b`` on the same samples, in points, with its bootstrap interval."""

    difference_pts: float
    low_pts: float
    high_pts: float
    n: int


def _paired(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise ValueError(f"paired outcomes need two non-empty (N,) arrays of one shape, got {a.shape} and {b.shape}")
    if not (np.isin(a, (0.0, 1.0)).all() and np.isin(b, (0.0, 1.0)).all()):
        raise ValueError("paired outcomes must be 0/1")
    return a, b


def paired_bootstrap(a: np.ndarray, b: np.ndarray, n_boot: int = 10000, seed: int = 0, level: float = LEVEL) -> PairedDifference:
    """Difference of the rates of 0/1 outcomes a and b (N,) on the same samples, in points, and its
    percentile bootstrap interval: each resample draws N samples with replacement, keeping each
    sample's pair of outcomes together, so what the two share does not widen the interval."""
    a, b = _paired(a, b)
    diff = 100.0 * (a - b)  # (N,), each -100, 0 or 100
    low, high = _percentiles(_bootstrap_means(diff, n_boot, seed), level)
    return PairedDifference(float(diff.mean()), low, high, len(diff))


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> float:
    """Exact two-sided McNemar p-value of 0/1 outcomes a and b (N,) on the same samples.

    Under the null both kinds of discordant pair (a right and b wrong, or the reverse) are
    equally likely, so the smaller count of the two is binomial(discordant, 1/2); the p-value
    doubles its lower tail, at most 1 (1 when no pair is discordant).
    """
    a, b = _paired(a, b)
    only_a, only_b = int(((a == 1) & (b == 0)).sum()), int(((a == 0) & (b == 1)).sum())
    discordant = only_a + only_b
    tail = sum(math.comb(discordant, k) for k in range(min(only_a, only_b) + 1))
    return float(min(Fraction(1), Fraction(2 * tail, 2**discordant)))
