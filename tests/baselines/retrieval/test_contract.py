"""locbench.testing's contract for the retrieval baseline, on the kit's generated scene."""

import numpy as np

from baselines.retrieval import RetrievalLocalizer
from locbench.testing import LocalizerContract


class TestRetrievalContract(LocalizerContract):
    localizer = RetrievalLocalizer
    bad_values = ({"grid_step": 0}, {"pca_dim": -1}, {"bin_sizes": []}, {"interpolate_top_k": 0})

    def test_shuffled_training_frames_give_the_same_descriptors(
        self, fitted, fitted_shuffled, scene
    ):
        """Not only the retrieved pose: the vocabulary (seeded sample, k-means seeding), the
        database's rows and every similarity are the same to the bit."""
        for key, array in fitted.descriptor.state().items():
            assert np.array_equal(array, fitted_shuffled.descriptor.state()[key]), key
        assert np.array_equal(fitted.database, fitted_shuffled.database)
        assert fitted.names == fitted_shuffled.names
        for sequence in scene.test:
            pairs = zip(fitted.localize(sequence), fitted_shuffled.localize(sequence), strict=True)
            for p, q in pairs:
                assert p.info["similarity"] == q.info["similarity"]
