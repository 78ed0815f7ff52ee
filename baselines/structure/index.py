"""The map index: 3D points, their track descriptors, and a visual vocabulary.

Every 3D point keeps the descriptors of all its observations, stored sorted by visual
word (an inverted file: a word's cost is its slice length); the vocabulary is a
two-level k-means tree. The design and its reference (Sattler et al., ICCV 2011):
docs/methods/baselines.md, "Mapping".
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from baselines.structure.features import SIFT_DIM, normalized_descriptors

NEAREST_BLOCK = 32768  # rows per product in _nearest
ASSIGN_BLOCK = NEAREST_BLOCK  # uint8 rows normalized at a time (16 MB as float32)
UNIT_CACHE_ROWS = 1 << 17  # unit rows MapIndex.unit_word keeps (64 MB)


def _nearest(points: np.ndarray, centres: np.ndarray, chunk: int = NEAREST_BLOCK) -> np.ndarray:
    """Index (N,) of the nearest centre (Euclidean) of each row; ties go to the lower index."""
    out = np.empty(len(points), dtype=np.int64)
    half_sq = 0.5 * (centres * centres).sum(1)
    for start in range(0, len(points), chunk):
        block = points[start : start + chunk]
        out[start : start + chunk] = np.argmax(block @ centres.T - half_sq, axis=1)
    return out


def kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iterations: int) -> np.ndarray:
    """Lloyd's k-means from k distinct random samples.

    Args:
        points: (N, D) float32.
        k: clusters (at most N).
        iterations: Lloyd iterations; an empty cluster is re-seeded with a random point.

    Returns:
        (k, D) float32 centres.
    """
    k = min(k, len(points))
    centres = points[rng.choice(len(points), size=k, replace=False)].copy()
    for _ in range(iterations):
        labels = _nearest(points, centres)
        counts = np.bincount(labels, minlength=k)
        # Per-cluster sums as a sparse one-hot product (np.add.at is ~50x slower).
        one_hot = sparse.csr_matrix(
            (np.ones(len(points), np.float32), (labels, np.arange(len(points)))),
            shape=(k, len(points)),
        )
        sums = np.asarray(one_hot @ points, dtype=np.float32)
        empty = counts == 0
        centres[~empty] = sums[~empty] / counts[~empty, None]
        if empty.any():
            centres[empty] = points[rng.choice(len(points), size=int(empty.sum()))]
    return centres.astype(np.float32)


@dataclass
class VocabularyTree:
    """A two-level k-means vocabulary.

    Attributes:
        top: (B, 128) float32 first-level centres.
        leaves: (W, 128) float32 word centres, grouped by first-level branch.
        leaf_start: (B + 1,) int64: the words of branch b are ``leaf_start[b]:leaf_start[b+1]``.
    """

    top: np.ndarray
    leaves: np.ndarray
    leaf_start: np.ndarray

    @property
    def words(self) -> int:
        return len(self.leaves)

    @classmethod
    def fit(
        cls,
        descriptors: np.ndarray,
        words: int,
        rng: np.random.Generator,
        iterations: int = 10,
        max_samples: int = 200_000,
    ) -> VocabularyTree:
        """Fit on (N, 128) descriptors: float32 unit rows, or uint8 (normalized after the
        sampling: only the ``max_samples`` rows fitted on are copied as float32);
        ``words`` is the target leaf count."""
        if len(descriptors) > max_samples:
            descriptors = descriptors[np.sort(rng.choice(len(descriptors), max_samples, False))]
        if descriptors.dtype == np.uint8:
            descriptors = normalized_descriptors(descriptors)
        words = max(1, min(words, len(descriptors)))
        branches = max(1, math.ceil(math.sqrt(words)))
        top = kmeans(descriptors, branches, rng, iterations)
        labels = _nearest(descriptors, top)
        leaves, starts = [], [0]
        per_branch = math.ceil(words / len(top))
        for b in range(len(top)):
            members = descriptors[labels == b]
            if len(members) == 0:
                leaf = top[b : b + 1]
            else:
                # Words per branch follow its share of the samples (at least one).
                share = max(1, round(words * len(members) / len(descriptors)))
                leaf = kmeans(members, min(share, 4 * per_branch), rng, iterations)
            leaves.append(leaf)
            starts.append(starts[-1] + len(leaf))
        return cls(top, np.concatenate(leaves).astype(np.float32), np.array(starts, np.int64))

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        """Word (N,) int64 of each (N, 128) descriptor: float32 unit rows, or uint8
        (normalized ``ASSIGN_BLOCK`` rows at a time, not copied whole as float32)."""
        out = np.empty(len(descriptors), dtype=np.int64)
        if len(descriptors) == 0:
            return out
        if descriptors.dtype == np.uint8:
            for lo in range(0, len(descriptors), ASSIGN_BLOCK):
                block = normalized_descriptors(descriptors[lo : lo + ASSIGN_BLOCK])
                out[lo : lo + ASSIGN_BLOCK] = self.assign(block)
            return out
        branch = _nearest(descriptors, self.top)
        for b in np.unique(branch):
            rows = np.flatnonzero(branch == b)
            lo, hi = self.leaf_start[b], self.leaf_start[b + 1]
            out[rows] = lo + _nearest(descriptors[rows], self.leaves[lo:hi])
        return out


WORD_MEAN_COLUMNS = 16


def word_means(
    descriptors: np.ndarray, descriptor_point: np.ndarray, word: np.ndarray, words: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One descriptor per (point, word) pair: the rounded mean of the pair's descriptors.

    Args:
        descriptors: (D, 128) uint8; descriptor_point, word: (D,) int64 each one's point
            and visual word; words: the vocabulary's size.

    Returns:
        (K, 128) uint8 means, (K,) int32 their points and (K,) int64 their words, for
        the K distinct pairs, ordered by (point, word).
    """
    key = np.asarray(descriptor_point, np.int64) * words + np.asarray(word, np.int64)
    pairs, group = np.unique(key, return_inverse=True)
    one_hot = sparse.csr_matrix(
        (np.ones(len(key), np.float64), (group.reshape(-1), np.arange(len(key)))),
        shape=(len(pairs), len(key)),
    )
    # Column blocks: the float64 copy of every descriptor at once would be 8x their size.
    sums = np.empty((len(pairs), SIFT_DIM), np.float64)
    for lo in range(0, SIFT_DIM, WORD_MEAN_COLUMNS):
        block = np.asarray(descriptors[:, lo : lo + WORD_MEAN_COLUMNS], np.float64)
        sums[:, lo : lo + WORD_MEAN_COLUMNS] = one_hot @ block
    counts = np.bincount(group.reshape(-1), minlength=len(pairs))
    means = np.rint(sums / counts[:, None]).astype(np.uint8)
    return means, (pairs // words).astype(np.int32), pairs % words


@dataclass
class MapIndex:
    """3D points and their descriptors sorted by visual word.

    Attributes:
        points_world: (P, 3) float64 point positions, metres.
        descriptors: (D, 128) uint8 track descriptors, sorted by word.
        descriptor_point: (D,) int32 point of each descriptor.
        descriptor_norm: (D,) float32 each descriptor's L2 norm (floored as
            :func:`normalized_descriptors` floors it): a word's unit rows are computed
            from the uint8 descriptors when searched (:meth:`unit_slice`), not kept.
        word_start: (W + 1,) int64: word w's descriptors are ``word_start[w]:word_start[w+1]``.
        vocabulary: the tree that assigns descriptors to words.
    """

    points_world: np.ndarray
    descriptors: np.ndarray
    descriptor_point: np.ndarray
    word_start: np.ndarray
    vocabulary: VocabularyTree
    descriptor_norm: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._unit_cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._unit_rows = 0
        self.descriptor_norm = np.empty(len(self.descriptors), np.float32)
        for lo in range(0, len(self.descriptors), ASSIGN_BLOCK):
            block = np.asarray(self.descriptors[lo : lo + ASSIGN_BLOCK], dtype=np.float32)
            norm = np.linalg.norm(block, axis=1)
            self.descriptor_norm[lo : lo + ASSIGN_BLOCK] = np.maximum(norm, 1e-6)

    def unit_slice(self, lo: int, hi: int) -> np.ndarray:
        """(hi - lo, 128) float32 unit rows of descriptors lo..hi, the very values
        :func:`normalized_descriptors` gives them."""
        block = self.descriptors[lo:hi].astype(np.float32)
        return np.divide(block, self.descriptor_norm[lo:hi, None], out=block)

    def unit_word(self, word: int) -> np.ndarray:
        """Word ``word``'s unit rows (:meth:`unit_slice`), the most recently searched
        words' kept up to ``UNIT_CACHE_ROWS`` rows in all (queries revisit words)."""
        cache = self._unit_cache
        block = cache.get(word)
        if block is not None:
            cache.move_to_end(word)
            return block
        block = self.unit_slice(int(self.word_start[word]), int(self.word_start[word + 1]))
        cache[word] = block
        self._unit_rows += len(block)
        while self._unit_rows > UNIT_CACHE_ROWS and len(cache) > 1:
            self._unit_rows -= len(cache.popitem(last=False)[1])
        return block

    @classmethod
    def build(
        cls,
        points_world: np.ndarray,
        descriptors: np.ndarray,
        descriptor_point: np.ndarray,
        words: int,
        rng: np.random.Generator,
        iterations: int = 10,
        word_mean: bool = False,
    ) -> MapIndex:
        """Fit the vocabulary on the map's descriptors and sort them into an inverted file.

        With ``word_mean`` a point keeps one descriptor per visual word its descriptors
        fall into, their integer mean (Sattler et al.'s ACG-Localizer), filed under that
        word; otherwise every descriptor is kept.
        """
        if len(descriptors) == 0:
            raise ValueError("MapIndex.build: the map has no descriptors")
        descriptors = np.asarray(descriptors, dtype=np.uint8)
        vocabulary = VocabularyTree.fit(descriptors, words, rng, iterations)
        word = vocabulary.assign(descriptors)
        if word_mean:
            descriptors, descriptor_point, word = word_means(
                descriptors, descriptor_point, word, vocabulary.words
            )
        return cls.from_vocabulary(points_world, descriptors, descriptor_point, vocabulary, word)

    @classmethod
    def from_vocabulary(
        cls,
        points_world: np.ndarray,
        descriptors: np.ndarray,
        descriptor_point: np.ndarray,
        vocabulary: VocabularyTree,
        word: np.ndarray | None = None,
    ) -> MapIndex:
        """The inverted file of (D, 128) uint8 descriptors; ``word`` (D,) their words
        (None: assigned by ``vocabulary``)."""
        if word is None:
            word = vocabulary.assign(np.asarray(descriptors, dtype=np.uint8))
        order = np.argsort(word, kind="stable")
        counts = np.bincount(word, minlength=vocabulary.words)
        word_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return cls(
            np.asarray(points_world, dtype=np.float64),
            np.ascontiguousarray(descriptors[order], dtype=np.uint8),
            np.asarray(descriptor_point, dtype=np.int32)[order],
            word_start,
            vocabulary,
        )

    @property
    def word_cost(self) -> np.ndarray:
        """(W,) descriptors per word: the cost of a linear search in that word."""
        return np.diff(self.word_start)

    def state(self) -> dict[str, np.ndarray]:
        """Arrays to save (see :meth:`from_state`)."""
        return {
            "points_world": self.points_world,
            "descriptors": self.descriptors,
            "descriptor_point": self.descriptor_point,
            "word_start": self.word_start,
            "vocabulary_top": self.vocabulary.top,
            "vocabulary_leaves": self.vocabulary.leaves,
            "vocabulary_leaf_start": self.vocabulary.leaf_start,
        }

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray]) -> MapIndex:
        """Rebuild from :meth:`state`; ValueError when the arrays are inconsistent."""
        vocabulary = VocabularyTree(
            np.asarray(arrays["vocabulary_top"], np.float32),
            np.asarray(arrays["vocabulary_leaves"], np.float32),
            np.asarray(arrays["vocabulary_leaf_start"], np.int64),
        )
        index = cls(
            np.asarray(arrays["points_world"], np.float64),
            np.asarray(arrays["descriptors"], np.uint8),
            np.asarray(arrays["descriptor_point"], np.int32),
            np.asarray(arrays["word_start"], np.int64),
            vocabulary,
        )
        d = len(index.descriptors)
        ok = (
            index.points_world.ndim == 2
            and index.points_world.shape[1] == 3
            and len(index.points_world) > 0
            and index.descriptors.shape == (d, SIFT_DIM)
            and index.descriptor_point.shape == (d,)
            and d > 0
            and (index.descriptor_point.min() >= 0)
            and (index.descriptor_point.max() < len(index.points_world))
            and index.word_start.shape == (vocabulary.words + 1,)
            and index.word_start[0] == 0
            and index.word_start[-1] == d
            and np.all(np.diff(index.word_start) >= 0)
            and vocabulary.leaf_start[-1] == vocabulary.words
            and len(vocabulary.leaf_start) == len(vocabulary.top) + 1
            and np.all(np.isfinite(index.points_world))
        )
        if not ok:
            raise ValueError("map index arrays are inconsistent")
        return index
