"""Vocabulary and map index."""

import numpy as np
import pytest

from baselines.structure.features import normalized_descriptors
from baselines.structure.index import MapIndex, VocabularyTree, word_means
from baselines.structure.localizer import vocabulary_size


def clustered(rng, clusters=20, per=30):
    centres = rng.random((clusters, 128)) ** 3
    points = np.repeat(centres, per, axis=0) + 0.01 * rng.random((clusters * per, 128))
    return (255 * points / points.max()).astype(np.uint8)


def test_vocabulary_assigns_clusters_consistently():
    rng = np.random.default_rng(0)
    descriptors = clustered(rng)
    unit = normalized_descriptors(descriptors)
    tree = VocabularyTree.fit(unit, 60, rng, iterations=10)
    assert 30 <= tree.words <= 90
    words = tree.assign(unit)
    # More words than clusters: no word mixes two tight clusters.
    cluster = np.arange(len(unit)) // 30
    for w in np.unique(words):
        assert len(np.unique(cluster[words == w])) == 1
    # The same rule assigns queries (any subset) as it assigned the map.
    np.testing.assert_array_equal(tree.assign(unit[::7]), words[::7])


def test_map_index_inverted_file_and_state_round_trip(monkeypatch):
    import baselines.structure.index as index_module

    rng = np.random.default_rng(1)
    descriptors = clustered(rng)
    point = np.arange(len(descriptors)) // 3
    index = MapIndex.build(rng.random((point.max() + 1, 3)), descriptors, point, 20, rng)
    assert index.word_cost.sum() == len(descriptors)
    words = index.vocabulary.assign(index.descriptors)
    assert np.all(np.diff(words) >= 0)  # sorted by word: each word is one slice
    # Compact types: uint8 descriptors, int32 points, a float32 norm per descriptor (the
    # unit rows a search needs are computed per word slice, equal to a whole copy's).
    assert index.descriptors.dtype == np.uint8 and index.descriptor_point.dtype == np.int32
    assert index.descriptor_norm.dtype == np.float32
    assert not any(  # no float copy of the descriptors is kept
        v.dtype.kind == "f" and v.shape == index.descriptors.shape
        for v in vars(index).values()
        if isinstance(v, np.ndarray)
    )
    np.testing.assert_array_equal(
        index.unit_slice(3, 40), normalized_descriptors(index.descriptors)[3:40]
    )
    # A word's cached unit rows are its slice's; the cache keeps its bound in rows.
    monkeypatch.setattr(index_module, "UNIT_CACHE_ROWS", 40)
    for w in list(range(index.vocabulary.words)) * 2:
        lo, hi = index.word_start[w], index.word_start[w + 1]
        np.testing.assert_array_equal(index.unit_word(w), index.unit_slice(lo, hi))
        assert index._unit_rows <= max(40, hi - lo)
    state = index.state()
    state["descriptor_point"] = state["descriptor_point"].astype(np.int64)  # an older save
    restored = MapIndex.from_state(state)
    np.testing.assert_array_equal(restored.descriptors, index.descriptors)
    assert restored.descriptor_point.dtype == np.int32
    broken = index.state()
    broken["word_start"] = broken["word_start"][:-1]
    with pytest.raises(ValueError):
        MapIndex.from_state(broken)


def test_vocabulary_size_follows_environment_and_map_size():
    assert vocabulary_size(0, "outdoor", 10_000_000, 50) == 10_000
    assert vocabulary_size(0, "indoor", 10_000_000, 50) == 1_000
    assert vocabulary_size(0, "outdoor", 20_000, 50) == 400  # small map: coarser
    assert vocabulary_size(64, "outdoor", 20_000, 50) == 64


def test_word_means_average_each_points_descriptors_within_a_word():
    descriptors = np.array([[10] * 128, [20] * 128, [31] * 128, [200] * 128], np.uint8)
    point = np.array([4, 4, 4, 1])
    word = np.array([2, 2, 0, 2])
    means, mean_point, mean_word = word_means(descriptors, point, word, words=3)
    # Pairs ordered by (point, word): (1, 2), (4, 0), (4, 2).
    np.testing.assert_array_equal(mean_point, [1, 4, 4])
    np.testing.assert_array_equal(mean_word, [2, 0, 2])
    np.testing.assert_array_equal(means[:, 0], [200, 31, 15])  # (10 + 20) / 2


def test_map_index_with_word_means_keeps_one_descriptor_per_point_and_word():
    rng = np.random.default_rng(2)
    descriptors = clustered(rng)
    point = np.arange(len(descriptors)) // 3  # three observations of each point
    xyz = rng.random((point.max() + 1, 3))
    full = MapIndex.build(xyz, descriptors, point, 20, np.random.default_rng(5))
    index = MapIndex.build(xyz, descriptors, point, 20, np.random.default_rng(5), word_mean=True)
    # The same vocabulary (same seed); one mean per distinct (point, word) pair.
    np.testing.assert_array_equal(index.vocabulary.leaves, full.vocabulary.leaves)
    word_of = full.vocabulary.assign(normalized_descriptors(descriptors))
    pairs = len(np.unique(point * full.vocabulary.words + word_of))
    assert len(index.descriptors) == pairs < len(descriptors)
    keys = index.descriptor_point * index.vocabulary.words
    keys += np.repeat(np.arange(index.vocabulary.words), index.word_cost)
    assert len(np.unique(keys)) == len(keys)  # a point appears once per word


def test_uint8_assignment_in_blocks_equals_the_whole_float_copy(monkeypatch):
    import baselines.structure.index as index_module

    rng = np.random.default_rng(4)
    uint8 = np.clip(clustered(rng) * 200, 0, 255).astype(np.uint8)
    vocabulary = VocabularyTree.fit(normalized_descriptors(uint8), 30, rng, 5)
    whole = vocabulary.assign(normalized_descriptors(uint8))
    monkeypatch.setattr(index_module, "ASSIGN_BLOCK", 64)
    np.testing.assert_array_equal(vocabulary.assign(uint8), whole)
    # Fitting on uint8 normalizes only the sampled rows: the same tree.
    fitted = VocabularyTree.fit(uint8, 30, np.random.default_rng(2), 5, max_samples=300)
    again = VocabularyTree.fit(
        normalized_descriptors(uint8), 30, np.random.default_rng(2), 5, max_samples=300
    )
    np.testing.assert_array_equal(fitted.leaves, again.leaves)
