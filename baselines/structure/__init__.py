"""Structure-based localization: the paper's "2D-3D Matching" column (Sattler et al. 2011).

Mapping (:mod:`.mapping`) builds a pycolmap model of the training images; the map
index (:mod:`.index`) keeps every 3D point's track descriptors under a visual
vocabulary; queries (:mod:`.query`) run the prioritized 2D-3D search, RANSAC and the
12-inlier gate. :class:`SfmSiftLocalizer` ties them together as ``sfm-sift``.
"""

from baselines.structure.localizer import SfmSiftLocalizer, gate_prediction

__all__ = ["SfmSiftLocalizer", "gate_prediction"]
