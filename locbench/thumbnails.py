"""Thumbnails of a scene's test frames, for the results page's frame browser.

Written where the scene is already loaded (when a job runs, :mod:`locbench.jobs`), never
by the report stage, which renders no scene: ``frames/<dataset>/<scene>/<index>.jpg``
in the run folder (:func:`locbench.store.thumbnail_path`; ``index``: the frame's row in
``predictions.csv``), once per scene, shared by its jobs. Small JPEGs (120 px wide,
quality 70: about 3 KB each), the same bytes for the same image.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from locbench import store
from locbench.datasets import Scene
from locbench.errors import LocbenchError

log = logging.getLogger(__name__)

WIDTH = 120  # px
QUALITY = 70  # JPEG quality


def thumbnail_jpeg(rgb: np.ndarray, width: int = WIDTH, quality: int = QUALITY) -> bytes:
    """JPEG bytes of an RGB uint8 image (H, W, 3) scaled to ``width`` px (aspect kept;
    area interpolation, so the same image always gives the same bytes)."""
    import cv2

    height = max(1, round(rgb.shape[0] * width / rgb.shape[1]))
    small = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(
        ".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:  # (cv2 gives no reason)
        raise ValueError("JPEG encoding failed")
    return data.tobytes()


def ensure_scene_thumbnails(
    run_dir: Path, dataset: str, scene: Scene, tx: store.Transaction | None = None
) -> int:
    """Write the thumbnails of ``scene``'s test frames that the run folder lacks
    (``dataset``: the name its jobs record, as the report reads it from metrics.csv).

    A frame whose image cannot be read gets none (the page shows a placeholder): a
    thumbnail never fails a job. ``tx``: the command's transaction (``evaluate``: its
    thumbnails commit with its jobs, or not at all); None: one of its own. Returns how
    many were written.
    """
    run_dir = Path(run_dir)
    frames = [frame for sequence in scene.test for frame in sequence]  # predictions.csv order
    paths = [run_dir / store.thumbnail_path(dataset, scene.name, i) for i in range(len(frames))]
    present = tx.is_file if tx is not None else Path.is_file
    missing = [(f, path) for f, path in zip(frames, paths, strict=True) if not present(path)]
    if not missing:
        return 0
    if tx is None:
        with store.Transaction(run_dir) as own:  # all at once; same bytes from any job
            return ensure_scene_thumbnails(run_dir, dataset, scene, own)
    written, unreadable = 0, []
    for frame, path in missing:
        try:
            data = thumbnail_jpeg(frame.load_image())
        except (LocbenchError, ValueError, OSError) as exc:
            unreadable.append(f"{frame.name}: {exc}")
            continue
        tx.write_bytes(path, data)
        written += 1
    if unreadable:  # one line for the scene, not one per frame
        log.warning(
            "%s: no thumbnail for %d of %d test frames (first: %s)",
            scene.name,
            len(unreadable),
            len(frames),
            unreadable[0],
        )
    return written
