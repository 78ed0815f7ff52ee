import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from locbench.geometry import Pose
from locbench.metrics import bootstrap_median_ci, frame_errors, recall_key, summarize


def test_frame_errors_hand_built():
    identity = Pose.identity()
    quarter = Pose(Rotation.from_euler("x", 90, degrees=True).as_matrix(), np.zeros(3))
    moved = Pose(np.eye(3), [-3.0, 0, -4.0])  # centre (3, 0, 4): 5 m away
    errors = frame_errors([identity, quarter, moved, None], [identity] * 4)
    np.testing.assert_allclose(errors[:3], [[0, 0], [0, 90], [5, 0]], atol=1e-12)
    assert errors[3, 0] == np.inf and errors[3, 1] == 180


def test_summary_counts_failures_in_all_query_statistics():
    errors = np.array([[0.1, 1.0], [0.2, 2.0], [0.3, 3.0], [np.inf, 180.0]])
    localized = np.array([True, True, True, False])
    s = summarize(errors, localized, times_s=np.array([0.01, 0.02, 0.03, 0.04]))
    assert s["queries"] == 4 and s["localized"] == 3
    assert s["localized_fraction"] == 0.75
    # the ordinary median of 4 values: the mean of the two middle ones
    assert s["median_translation_m"] == pytest.approx(0.25)
    assert s["median_rotation_deg"] == pytest.approx(2.5)
    assert s["mean_translation_m"] == np.inf
    assert s["mean_rotation_deg"] == pytest.approx((1 + 2 + 3 + 180) / 4)
    assert s["median_translation_localized_m"] == pytest.approx(0.2)
    assert s["mean_translation_localized_m"] == pytest.approx(0.2)
    # strictly below both thresholds: (0.2 m, 2.0°) is not under (0.25 m, 2°)
    assert s[recall_key(0.25, 2)] == 0.25
    assert s[recall_key(0.5, 5)] == 0.75
    assert s["median_time_ms"] == pytest.approx(25)


def test_median_of_an_even_count_straddling_a_failure_is_inf():
    errors = np.array([[0.1, 1.0], [0.2, 2.0], [np.inf, 180.0], [np.inf, 180.0]])
    s = summarize(errors, np.array([True, True, False, False]))
    assert s["median_translation_m"] == np.inf  # mean of 0.2 and inf
    assert s["median_rotation_deg"] == pytest.approx(91.0)


def test_median_is_a_failure_when_most_queries_fail():
    errors = np.array([[0.1, 1.0], [np.inf, 180.0], [np.inf, 180.0]])
    s = summarize(errors, np.array([True, False, False]))
    assert s["median_translation_m"] == np.inf and s["median_rotation_deg"] == 180
    assert s["median_translation_localized_m"] == pytest.approx(0.1)


def test_user_thresholds_add_recall_columns():
    s = summarize(np.array([[1.0, 1.0]]), np.array([True]), thresholds=[(2.0, 3.0)])
    assert s["recall_2m_3deg"] == 1.0 and s["recall_0.25m_2deg"] == 0.0


def test_thresholds_that_round_alike_keep_columns_of_their_own():
    s = summarize(np.array([[2.00000015, 1.0]]), np.array([True]),
                  thresholds=[(2.0000001, 10), (2.0000002, 10), (5.0000001, 10)])  # fmt: skip
    assert s["recall_2.0000001m_10deg"] == 0.0 and s["recall_2.0000002m_10deg"] == 1.0
    assert "recall_5.0000001m_10deg" in s and "recall_5m_10deg" in s
    assert (
        recall_key(0.25, 2.0) == "recall_0.25m_2deg" and recall_key(1e-7, 1) == "recall_1e-07m_1deg"
    )


def test_bootstrap_interval_brackets_the_median_and_is_reproducible():
    values = np.random.default_rng(0).exponential(1.0, size=301)
    low, high = bootstrap_median_ci(values, seed=3)
    assert low < np.median(values) < high
    assert (low, high) == bootstrap_median_ci(values, seed=3)
    assert bootstrap_median_ci(np.full(5, np.inf)) == (np.inf, np.inf)


def test_bootstrap_interval_is_the_iid_percentile_bootstrap_of_all_queries():
    """The interval metrics.csv records: medians of N queries drawn i.i.d. with
    ``default_rng(seed).integers``, the ends order statistics of the replicates."""
    values = np.random.default_rng(1).exponential(1.0, size=60)
    values[::7] = np.inf
    rng = np.random.default_rng(4)
    medians = np.median(values[rng.integers(0, 60, size=(200, 60))], axis=1)
    expected = np.quantile(medians, [0.05, 0.95], method="inverted_cdf")
    assert bootstrap_median_ci(values, resamples=200, level=0.9, seed=4) == tuple(expected)
    assert np.isnan(bootstrap_median_ci(np.array([]))).all()
