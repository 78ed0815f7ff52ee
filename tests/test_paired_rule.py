"""The paired hierarchical bootstrap (run_statistics' rule): seeds inside the interval,
rotation beside translation, p-values, and the cases the issue names."""

import numpy as np
import pytest

from locbench import bootstrap, run_statistics
from locbench.bootstrap import block_indices, percentile_interval, seed_indices


def cell(errors: np.ndarray, rotation: np.ndarray | None = None) -> run_statistics.QueryErrors:
    """A cell's (S, N) errors in walks of 100 frames; rotation (degrees) 10x unless given."""
    errors = np.atleast_2d(errors)
    rotation = 10 * errors if rotation is None else np.atleast_2d(rotation)
    n = errors.shape[1]
    names = tuple(f"seq{i // 100}/frame{i:05d}.png" for i in range(n))
    sequences = tuple(f"seq{i // 100}" for i in range(n))
    return run_statistics.QueryErrors(names, sequences, tuple(range(len(errors))), errors, rotation)


def small_noise(rng: np.random.Generator, seeds: int, n: int = 300) -> np.ndarray:
    """Per-query noise of a few millimetres about 0 (seed offsets are added by the test)."""
    return 0.005 * rng.standard_normal((seeds, n))


def test_one_seed_8cm_worse_on_every_query_is_separated():
    base = 1.0 + small_noise(np.random.default_rng(1), 1)
    d = run_statistics.paired_difference(cell(base), cell(base + 0.08))
    assert d.translation_separated and d.separated and d.p_translation == 0.0
    assert d.low_m == pytest.approx(0.08) and not d.covers_seeds
    assert (d.seeds_a, d.seeds_b) == (1, 1)


def test_three_seeds_spread_by_metres_are_not_separated_from_three_at_a():
    """Seeds' medians A - 2.5, A + 0.5, A + 3.5 against three seeds at A, per-query noise
    of millimetres: the seeds' mean is 0.5 m off, their spread 3 m. The query-only rule
    (today's) separates them; the hierarchical rule does not."""
    rng = np.random.default_rng(3)
    a_errors = 5.0 + small_noise(rng, 3)
    b_errors = 5.0 + np.array([[-2.5], [0.5], [3.5]]) + small_noise(rng, 3)
    a, b = cell(a_errors), cell(b_errors)
    d = run_statistics.paired_difference(a, b)
    assert d.difference_m == pytest.approx(0.5, abs=0.01)
    assert not d.translation_separated and d.low_m < 0 < d.high_m and d.p_translation > 0.05
    assert d.covers_seeds and (d.seeds_a, d.seeds_b) == (3, 3)
    # today's rule: the same query draws, the seeds' medians averaged as measured
    rng = np.random.default_rng([0, 0])
    idx = block_indices(a.sequences, 10, 2000, rng)  # the former default
    found = run_statistics.difference_replicates(
        a_errors, b_errors, idx, seed_indices(3, 2000, rng), seed_indices(3, 2000, rng)
    )
    low, high = percentile_interval(found.query_replicates, run_statistics.LEVEL)
    assert low > 0.45 and high < 0.55  # separated: an interval of millimetres
    assert run_statistics.decide(found).low < 0 < run_statistics.decide(found).high


def test_a_rotation_difference_alone_separates_and_both_intervals_are_given():
    rng = np.random.default_rng(5)
    base = 1.0 + small_noise(rng, 1)
    rotation = 3.0 + small_noise(rng, 1)
    d = run_statistics.paired_difference(cell(base, rotation), cell(base, rotation + 0.5))
    assert not d.translation_separated and d.rotation_separated and d.separated
    assert d.difference_m == 0.0 and d.p_translation == 1.0 and d.p_rotation == 0.0
    assert d.rotation_difference_deg == pytest.approx(0.5)
    assert d.rotation_low_deg == pytest.approx(0.5) == d.rotation_high_deg


def test_the_average_row_counts_each_scenes_seeds():
    rng = np.random.default_rng(9)
    spread = np.array([[-2.5], [0.5], [3.5]])
    pairs = [
        (cell(5.0 + small_noise(rng, 3)), cell(5.0 + spread + small_noise(rng, 3)))
        for _ in range(2)
    ]
    d = run_statistics.average_paired_difference(pairs)
    assert not d.translation_separated and d.covers_seeds
    worse = [(a, cell(a.errors + 0.08, a.rotation_errors)) for a, _ in pairs]
    assert run_statistics.average_paired_difference(worse).translation_separated


def test_the_interval_is_reproducible_and_each_cells_seeds_are_drawn():
    rng = np.random.default_rng(11)
    a = cell(1.0 + np.array([[0.0], [0.2], [0.4]]) + small_noise(rng, 3))
    b = cell(1.1 + np.array([[0.0], [0.2], [0.4]]) + small_noise(rng, 3))
    first, again = run_statistics.paired_difference(a, b), run_statistics.paired_difference(a, b)
    assert first == again
    other = run_statistics.paired_difference(a, b, seed=1)
    assert other.low_m != first.low_m  # the seeds' draws differ with the bootstrap seed


def test_seed_draws_and_their_means():
    rng = np.random.default_rng(0)
    draws = bootstrap.seed_indices(3, 4000, rng)
    assert draws.shape == (4000, 3) and draws.min() == 0 and draws.max() == 2
    values = np.repeat(np.array([[1.0], [2.0], [6.0]]), 4000, axis=1)
    means = bootstrap.resampled_seed_means(values, draws)
    # centred on the seeds' mean, variance s^2 / S (not (S - 1) / S of it)
    assert np.mean(means) == pytest.approx(3.0, abs=0.05)
    assert np.var(means) == pytest.approx(np.var([1.0, 2.0, 6.0], ddof=1) / 3, rel=0.08)
    one = bootstrap.resampled_seed_means(values[:1], bootstrap.seed_indices(1, 4000, rng))
    assert np.all(one == 1.0)
    with_inf = bootstrap.resampled_seed_means(np.r_[values[:2], np.full((1, 4000), np.inf)], draws)
    assert not np.isnan(with_inf).any()
    with pytest.raises(ValueError):
        bootstrap.seed_indices(0, 3, rng)


def test_two_sided_p_value_agrees_with_the_interval():
    replicates = np.r_[np.full(30, -1.0), np.arange(1.0, 971.0)]  # 3% at or below 0
    assert bootstrap.two_sided_p_value(replicates) == pytest.approx(0.06)
    low, _ = bootstrap.percentile_interval(replicates, 0.95)
    assert low < 0  # p = 0.06 >= 0.05: the 95% interval contains 0
    low, _ = bootstrap.percentile_interval(replicates, 0.90)
    assert low > 0  # p = 0.06 < 0.10: the 90% interval excludes it
    assert bootstrap.two_sided_p_value(np.zeros(10)) == 1.0
    assert bootstrap.two_sided_p_value(np.array([])) == 1.0


def test_p_values_with_few_seeds_are_never_below_welchs():
    """Three seeds a metre apart, 10 m between the cells: no replicate reaches 0, yet the
    p-value is Welch's (about 0.002 at 4 df), not 0: Holm compares it with alpha / m."""
    rng = np.random.default_rng(13)
    spread = np.array([[0.0], [1.0], [2.0]])
    a = cell(5.0 + spread + small_noise(rng, 3))
    b = cell(9.0 + spread + small_noise(rng, 3))
    d = run_statistics.paired_difference(a, b)
    assert d.translation_separated and 0.0 < d.p_translation < 0.05


def test_blocks_chosen_from_the_data_grow_with_the_frames_correlation():
    rng = np.random.default_rng(5)
    iid = 1.0 + 0.01 * rng.standard_normal((2, 300))
    drift = np.cumsum(0.002 * rng.standard_normal((2, 300)), axis=1)  # a random walk
    flat = run_statistics.paired_difference(cell(iid[:1]), cell(iid[1:]))
    slow = run_statistics.paired_difference(cell(1 + drift[:1]), cell(1 + drift[1:]))
    assert flat.block == run_statistics.AUTO and len(flat.blocks) == 3
    assert max(flat.blocks) <= 2 < min(slow.blocks)
    fixed = run_statistics.paired_difference(cell(iid[:1]), cell(iid[1:]), block=10)
    assert fixed.block == 10 and fixed.blocks == (10, 10, 10)


def test_one_seed_frames_that_drift_get_the_walk_segments_floor_and_two_seeds_not():
    """Frames that drift slowly (AR(1), r = 0.97: a walk holds few independent stretches):
    with one seed a cell the rule's interval holds the replicates' own and is at least the
    t interval of the spread between the walks' segments; with two seeds a cell the seeds
    cover a seed's own query noise and no floor is added."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(6)
    drift = lfilter([np.sqrt(1 - 0.97**2)], [1, -0.97], rng.standard_normal((4, 500)))
    errors = 1.0 + 0.05 * drift[:, 200:]
    a, b = cell(errors[:1]), cell(errors[1:2])
    translation, _ = run_statistics.pair_replicates(a, b, run_statistics.AUTO, 2000, (0, 0))
    assert translation.walk_terms and np.isfinite(translation.block_dof)
    decision = run_statistics.decide(translation)
    low, high = percentile_interval(translation.replicates, run_statistics.LEVEL)
    assert decision.low <= low and high <= decision.high
    ((variance, dof),) = translation.walk_terms
    half = float(run_statistics.stdtrit(dof, 0.975)) * np.sqrt(variance)
    assert decision.high - translation.point >= half - 1e-12
    assert translation.point - decision.low >= half - 1e-12
    two = run_statistics.pair_replicates(
        cell(errors[:2]), cell(errors[2:]), run_statistics.AUTO, 2000, (0, 0)
    )[0]
    assert not two.walk_terms and not np.isfinite(two.block_dof) and two.seed_terms
