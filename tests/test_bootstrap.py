"""locbench.bootstrap: moving-block indices (block 1: the i.i.d. bootstrap) and intervals."""

import numpy as np
import pytest
from scipy.signal import lfilter

from locbench import bootstrap


def test_block_indices_stay_inside_each_sequence_and_keep_runs_of_frames():
    sequences = ["s0"] * 23 + ["s1"] * 5
    idx = bootstrap.block_indices(sequences, 10, 50, np.random.default_rng(0))
    assert idx.shape == (50, 28)
    assert ((idx[:, :23] < 23).all()) and ((idx[:, 23:] >= 23).all())
    assert (np.diff(idx[:, :10], axis=1) == 1).all()  # the first block: 10 consecutive frames
    assert (idx[:, 23:] == np.arange(23, 28)).all()  # a walk shorter than a block: itself
    with pytest.raises(ValueError):
        bootstrap.block_indices(sequences, 0, 5, np.random.default_rng(0))


@pytest.mark.parametrize("n", [1, 2, 57])
def test_blocks_of_one_frame_in_one_sequence_are_the_iid_bootstrap_draw_for_draw(n):
    """What keeps metrics.bootstrap_median_ci's numbers: the same generator calls."""
    idx = bootstrap.block_indices(("",) * n, 1, 300, np.random.default_rng(7))
    iid = np.random.default_rng(7).integers(0, n, size=(300, n))
    assert idx.dtype == iid.dtype and np.array_equal(idx, iid)


def test_percentile_interval_ends_are_replicates_even_next_to_inf():
    replicates = np.r_[np.arange(1.0, 100.0), np.inf]  # 100 replicates, one inf
    assert bootstrap.percentile_interval(replicates, 0.9) == (5.0, 95.0)
    assert bootstrap.percentile_interval(replicates, 0.99) == (1.0, np.inf)
    low, high = bootstrap.percentile_interval(np.full(10, np.inf), 0.95)
    assert low == high == np.inf


@pytest.mark.parametrize("sequences", [[], (), np.array([], dtype=object)])
def test_no_queries_give_empty_replicates_and_draw_nothing(sequences):
    rng = np.random.default_rng(0)
    idx = bootstrap.block_indices(sequences, 5, 7, rng)
    assert idx.shape == (7, 0) and idx.dtype == np.int64
    assert rng.integers(0, 1000) == np.random.default_rng(0).integers(0, 1000)


def test_block_indices_take_one_length_per_sequence():
    labels = ["a"] * 30 + ["b"] * 12
    idx = bootstrap.block_indices(labels, (10, 3), 50, np.random.default_rng(0))
    assert idx.shape == (50, 42)
    assert np.all(idx[:, :30] < 30) and np.all(idx[:, 30:] >= 30)
    # b's blocks of 3: frames 30-32, 33-35, ... each a run of consecutive frames
    runs = idx[:, 30:].reshape(50, 4, 3)
    assert np.all(np.diff(runs, axis=2) == 1)
    with pytest.raises(ValueError, match="2 block lengths for 1 sequences"):
        bootstrap.block_indices(["a"] * 5, (2, 2), 3, np.random.default_rng(0))


def _ar1(r: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """A unit-variance AR(1) series of correlation r (its first 200 frames dropped)."""
    return lfilter([np.sqrt(1 - r * r)], [1, -r], rng.standard_normal(n + 200))[200:]


@pytest.mark.parametrize("r", [0.5, 0.8])
def test_correlation_length_of_an_ar1_series_is_2r_over_1_minus_r2(r):
    rng = np.random.default_rng(3)
    found = bootstrap.correlation_length([_ar1(r, 20_000, rng) for _ in range(4)])
    assert found == pytest.approx(2 * r / (1 - r * r), rel=0.25)


def test_correlation_length_is_0_for_iid_constant_and_too_short_series():
    rng = np.random.default_rng(4)
    assert bootstrap.correlation_length([rng.standard_normal(5000)]) < 0.2
    assert bootstrap.correlation_length([np.ones(100)]) == 0.0
    assert bootstrap.correlation_length([np.arange(2.0)]) == 0.0
    assert bootstrap.correlation_length([]) == 0.0
