"""``locbench bench structure``: its tables (the figures are measured, not tested)."""

from baselines.structure.bench import markdown


def test_markdown_prints_the_mapping_split_and_the_ratio_to_opencv_sift():
    row = {
        "scene": "s",
        "preset": None,
        "train": 300,
        "test": 100,
        "localized_fraction": 1.0,
        "median_translation_m": 0.0062,
        "median_rotation_deg": 0.024,
        "mapping_s": 71.8,
        "fit_features_s": 40.7,
        "fit_matching_s": 17.6,
        "fit_reconstruction_s": 8.8,
        "fit_vocabulary_s": 3.7,
        "points3D": 55242,
        "vocabulary_words": 4962,
        "median_features_ms": 90.0,
        "median_after_features_ms": 8.0,
        "median_matching_ms": 6.5,
        "median_ransac_ms": 1.5,
        "median_total_ms": 98.0,
        "median_opencv_sift_ms": 60.0,
        "median_ratio_to_opencv": 1.63,
    }
    failed = {"scene": "f", "preset": "paper", "train": 4, "test": 2, "failed": "no pairs"}
    accuracy, speed = markdown([row, failed]).split("\n\n")
    assert "| s | default | 300/100 | 100.0% | 0.62 | 0.024 | 71.8 | 40.7 / 17.6 / 8.8 / 3.7 |" in (
        accuracy
    )
    assert "| f | paper | 4/2 | failed: no pairs |" in accuracy
    assert speed.splitlines()[-1] == "| s | default | 90.0 | 8.0 | 6.5 | 1.5 | 98.0 | 60.0 | 1.63 |"
