"""Intervals and paired tests against closed forms, hand counts and plain reference loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zstl.evaluation import stats


def _wilson_reference(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson bounds in their other closed form: (2s + z^2 -+ z sqrt(z^2 + 4 s (n - s) / n)) / (2 (n + z^2))."""
    root = z * math.sqrt(z * z + 4 * successes * (n - successes) / n)
    return tuple(100 * (2 * successes + z * z + sign * root) / (2 * (n + z * z)) for sign in (-1, 1))


@pytest.mark.parametrize("successes, n", [(0, 10), (10, 10), (5, 10), (68, 100), (1, 3), (999, 1000)])
def test_wilson_matches_its_closed_form(successes: int, n: int) -> None:
    assert stats.wilson_interval(successes, n) == pytest.approx(_wilson_reference(successes, n), abs=1e-9)


def test_wilson_matches_published_values_and_keeps_its_ends_inside_0_100() -> None:
    assert stats.wilson_interval(5, 10) == pytest.approx((23.66, 76.34), abs=0.005)  # Newcombe (1998), 5/10
    assert stats.wilson_interval(0, 10) == (0.0, pytest.approx(27.75, abs=0.005))
    assert stats.wilson_interval(10, 10) == (pytest.approx(72.25, abs=0.005), 100.0)
    low, high = stats.wilson_interval(68, 100)
    assert low < 68.0 < high and high - low < 2 * 1.96 * math.sqrt(0.68 * 0.32 / 100) * 100


def test_wilson_of_no_samples_is_none_and_impossible_counts_are_refused() -> None:
    assert stats.wilson_interval(0, 0) is None
    with pytest.raises(ValueError, match="within"):
        stats.wilson_interval(11, 10)


def test_binary_interval_counts_the_ones_and_refuses_fractions() -> None:
    assert stats.binary_interval(np.array([1.0, 0.0, 1.0, 1.0])) == stats.wilson_interval(3, 4)
    assert stats.binary_interval(np.zeros(0)) is None
    with pytest.raises(ValueError, match="0/1"):
        stats.binary_interval(np.array([0.5, 1.0]))


def test_bootstrap_interval_matches_a_plain_loop_and_does_not_depend_on_the_chunk_size(monkeypatch: pytest.MonkeyPatch) -> None:
    values = np.random.default_rng(3).random(50)
    rng = np.random.default_rng(7)
    means = [100 * values[rng.integers(0, 50, size=50)].mean() for _ in range(300)]
    expected = tuple(np.percentile(means, [2.5, 97.5]))
    assert stats.bootstrap_interval(values, n_boot=300, seed=7) == pytest.approx(expected)
    monkeypatch.setattr(stats, "_RESAMPLED_VALUES", 120)  # two resamples per chunk
    assert stats.bootstrap_interval(values, n_boot=300, seed=7) == pytest.approx(expected)


def test_bootstrap_interval_is_seeded_and_brackets_the_mean() -> None:
    values = np.random.default_rng(0).random(200)
    first, again = stats.bootstrap_interval(values, seed=1), stats.bootstrap_interval(values, seed=1)
    assert first == again and first != stats.bootstrap_interval(values, seed=2)
    assert first[0] < 100 * values.mean() < first[1]
    assert stats.bootstrap_interval(np.full(20, 0.25)) == (25.0, 25.0)
    assert stats.bootstrap_interval(np.zeros(0)) is None


def test_paired_bootstrap_of_identical_outcomes_is_exactly_zero() -> None:
    a = (np.random.default_rng(0).random(100) < 0.6).astype(float)
    assert stats.paired_bootstrap(a, a.copy()) == stats.PairedDifference(0.0, 0.0, 0.0, 100)


def test_paired_bootstrap_is_seeded_and_brackets_the_difference() -> None:
    rng = np.random.default_rng(1)
    a, b = (rng.random(300) < 0.7).astype(float), (rng.random(300) < 0.5).astype(float)
    result = stats.paired_bootstrap(a, b, n_boot=2000, seed=4)
    assert result == stats.paired_bootstrap(a, b, n_boot=2000, seed=4)
    assert result.difference_pts == pytest.approx(100 * (a.mean() - b.mean()))
    assert result.low_pts < result.difference_pts < result.high_pts
    assert stats.paired_bootstrap(b, a, n_boot=2000, seed=4).difference_pts == pytest.approx(-result.difference_pts)


def test_paired_bootstrap_pairs_the_samples() -> None:
    """b is a with 5 of 100 samples flipped from 1 to 0: paired, the interval is that of 5 discordant
    samples, far narrower than two independent samples of 100 would give."""
    a = np.ones(100)
    b = a.copy()
    b[:5] = 0.0
    result = stats.paired_bootstrap(a, b, n_boot=2000)
    assert result.difference_pts == pytest.approx(5.0) and result.low_pts >= 0.0 and result.high_pts < 12.0


def _pairs(only_a: int, only_b: int, both: int = 0, neither: int = 0) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1] * only_a + [0] * only_b + [1] * both + [0] * neither, dtype=float)
    b = np.array([0] * only_a + [1] * only_b + [1] * both + [0] * neither, dtype=float)
    return a, b


@pytest.mark.parametrize(
    "only_a, only_b, p",
    [
        (0, 0, 1.0),  # no discordant pair
        (5, 0, 2 / 32),  # 2 * P(X <= 0), X ~ Bin(5, 1/2)
        (1, 1, 1.0),  # 2 * 3/4, capped
        (8, 2, 2 * (1 + 10 + 45) / 1024),
        (2, 8, 2 * (1 + 10 + 45) / 1024),
    ],
)
def test_mcnemar_exact_on_hand_counts(only_a: int, only_b: int, p: float) -> None:
    assert stats.mcnemar_exact(*_pairs(only_a, only_b, both=1)) == pytest.approx(p, rel=1e-12)
    assert stats.mcnemar_exact(*_pairs(only_a, only_b, both=40, neither=17)) == pytest.approx(p, rel=1e-12)  # concordant pairs do not count


def test_mcnemar_exact_stays_finite_for_many_discordant_pairs() -> None:
    p = stats.mcnemar_exact(*_pairs(600, 400))
    assert 0.0 < p < 1e-9


def test_paired_statistics_refuse_unpaired_or_fractional_outcomes() -> None:
    with pytest.raises(ValueError, match="shape"):
        stats.mcnemar_exact(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="non-empty"):
        stats.paired_bootstrap(np.zeros(0), np.zeros(0))
    with pytest.raises(ValueError, match="0/1"):
        stats.paired_bootstrap(np.array([0.5, 1.0]), np.ones(2))
