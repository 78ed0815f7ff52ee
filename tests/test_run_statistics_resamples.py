"""The resampled medians read off counts, and the draws and medians a table's comparisons
share, give the numbers of the implementation they replaced (kept here as the reference):
each replicate's median taken by np.median of the resample, every comparison drawing its
own stream."""

import dataclasses

import numpy as np
import pytest

from locbench import bootstrap, metrics, run_statistics
from locbench.run_statistics import QueryErrors


def reference_medians(errors: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The replaced run_statistics._medians: (S, R), the resample of each seed built."""
    n = idx.shape[1]
    if n % 2 and n > 1:
        return np.stack([np.partition(row[idx], n // 2, axis=1)[:, n // 2] for row in errors])
    return np.stack([np.median(row[idx], axis=1) for row in errors])


def reference_replicates(a: QueryErrors, b: QueryErrors, block, resamples, seed):
    """The replaced run_statistics.pair_replicates: its own draws, its own medians."""
    b = b.aligned_to(a.queries)
    rng = np.random.default_rng(list(seed))
    idx = bootstrap.block_indices(a.sequences, block, resamples, rng)
    draws_a = bootstrap.seed_indices(len(a.seeds), resamples, rng)
    draws_b = bootstrap.seed_indices(len(b.seeds), resamples, rng)
    return tuple(
        run_statistics._from_medians(
            x, y, reference_medians(x, idx), reference_medians(y, idx), draws_a, draws_b
        )
        for x, y in ((a.errors, b.errors), (a.rotation_errors, b.rotation_errors))
    )


def reference_median_ci(values, *, resamples=1000, level=0.95, seed=0):
    """The replaced metrics.bootstrap_median_ci."""
    values = np.asarray(values, dtype=np.float64)
    idx = bootstrap.block_indices(("",) * len(values), 1, resamples, np.random.default_rng(seed))
    return bootstrap.percentile_interval(np.median(values[idx], axis=1), level)


def random_values(rng: np.random.Generator, n: int, kind: int) -> np.ndarray:
    values = np.round(np.exp(rng.standard_normal(n)), int(rng.integers(0, 3)))  # with ties
    if kind == 1:
        values[rng.random(n) < 0.3] = np.inf  # failures
    elif kind == 2:
        values[:] = np.inf
    elif kind == 3:
        values[rng.random(n) < 0.2] = np.nan
    return values


def test_resampled_medians_are_numpys_medians_of_the_resamples():
    rng = np.random.default_rng(1)
    for trial in range(400):
        n = int(rng.integers(1, 80))
        m = n if trial % 3 else int(rng.integers(1, 90))  # M draws of N values
        values = random_values(rng, n, trial % 4)
        idx = rng.integers(0, n, (int(rng.integers(1, 30)), m))
        expected = np.median(values[idx], axis=1)
        got = bootstrap.resampled_medians(values, idx)
        assert np.array_equal(got, expected, equal_nan=True), trial
        counts = bootstrap.resample_counts(idx, n)
        assert np.array_equal(bootstrap.resampled_medians(values, idx, counts), got, True)


@pytest.mark.parametrize("m", [600, 601])
def test_a_median_far_from_the_values_middle_is_still_exact(m):
    """Draws of the smallest values only: every replicate's median falls outside the
    window of sorted positions that the counts are summed over first."""
    rng = np.random.default_rng(2)
    values = rng.permutation(np.arange(1000.0))
    idx = rng.choice(np.flatnonzero(values < 100), size=(20, m))
    idx[:5] = rng.integers(0, 1000, (5, m))  # and a few that fall inside it
    assert np.array_equal(bootstrap.resampled_medians(values, idx), np.median(values[idx], 1))


def random_cell(rng, sequences, seeds, scale):
    n = len(sequences)
    errors = scale * np.exp(rng.standard_normal((seeds, n)))
    errors[rng.random((seeds, n)) < 0.05] = np.inf
    rotations = np.where(np.isinf(errors), 180.0, 3.0 * errors)
    names = tuple(f"f{i}" for i in range(n))
    return QueryErrors(names, tuple(sequences), tuple(range(seeds)), errors, rotations)


def assert_same(found, expected):
    for got, want in zip(found, expected, strict=True):
        assert got.point == want.point or (np.isnan(got.point) and np.isnan(want.point))
        assert np.array_equal(got.replicates, want.replicates, equal_nan=True)
        assert np.array_equal(got.query_replicates, want.query_replicates, equal_nan=True)
        assert got.shared_variance == want.shared_variance or (
            np.isnan(got.shared_variance) and np.isnan(want.shared_variance)
        )
        assert got.seed_terms == want.seed_terms


@pytest.mark.parametrize("n", [41, 60])  # odd and even: one order statistic or two
def test_shared_draws_and_medians_give_each_comparisons_own_numbers(n):
    rng = np.random.default_rng(n)
    sequences = ["s1"] * (n // 2) + ["s2"] * (n - n // 2)
    cells = [random_cell(rng, sequences, int(s), 0.1 * (k + 1)) for k, s in enumerate((3, 1, 2, 3))]
    shared = run_statistics._Resamples()
    # a row's comparisons (one stream), then another stream's (an Average's scene 1)
    for seed in ((0, 0), (0, 1)):
        for b in cells[1:]:
            found = run_statistics.pair_replicates(cells[0], b, 5, 200, seed, shared)
            assert_same(found, reference_replicates(cells[0], b, 5, 200, seed))
    # a contender whose queries come in another order is aligned first, as before
    order = rng.permutation(n)
    shuffled = dataclasses.replace(
        cells[1],
        queries=tuple(cells[1].queries[i] for i in order),
        sequences=tuple(cells[1].sequences[i] for i in order),
        errors=cells[1].errors[:, order],
        rotation_errors=cells[1].rotation_errors[:, order],
    )
    found = run_statistics.pair_replicates(cells[0], shuffled, 5, 200, (0, 0), shared)
    assert_same(found, reference_replicates(cells[0], shuffled, 5, 200, (0, 0)))


def test_a_jobs_median_interval_is_the_one_of_the_resamples():
    rng = np.random.default_rng(3)
    for trial in range(30):
        values = random_values(rng, int(rng.integers(1, 300)), trial % 4)
        got = metrics.bootstrap_median_ci(values, resamples=200, seed=trial)
        expected = reference_median_ci(values, resamples=200, seed=trial)
        assert np.array_equal(got, expected, equal_nan=True), trial
