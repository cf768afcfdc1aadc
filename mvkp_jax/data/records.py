"""The record of one annotated real object, which every real-image loader returns
(``pascal3d``, ``objectnet3d``, ``keypoint5``, ``folder``) and ``real.RealDataset`` turns into
batches."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mvkp_jax import keypoints as kp_lib


@dataclasses.dataclass(frozen=True, eq=False)
class RealObject:
    """One annotated object of a real image (original-image pixels, ``batch`` conventions).

    Attributes:
      source: dataset name ("pascal3d", "objectnet3d", "keypoint5", "folder").
      image_id: image id within the dataset.
      image_path: the image file.
      category: our category name (chair, sofa, bed, table).
      object_index: 0-based index of the object in its annotation file.
      box: (4,) float (x1, y1, x2, y2) in pixel edges, 0-based.
      angles: (3,) float azimuth, elevation, tilt in degrees (``geometry`` convention);
        zeros when ``has_pose`` is False.
      has_pose: whether ``angles`` is an annotation.
      keypoints: (N, 2) float (x, y) pixels in schema order; NaN where not visible.
      keypoint_visible: (N,) bool.
      difficult, truncated, occluded: annotation flags (False when unknown).
      cad_index: 0-based CAD model index, -1 when unknown.
    """

    source: str
    image_id: str
    image_path: Path
    category: str
    object_index: int
    box: np.ndarray
    angles: np.ndarray
    has_pose: bool
    keypoints: np.ndarray
    keypoint_visible: np.ndarray
    difficult: bool = False
    truncated: bool = False
    occluded: bool = False
    cad_index: int = -1


def schema_names(category: str) -> tuple[str, ...]:
    """Sparse keypoint names of ``category`` in schema order."""
    return tuple(kp_lib.get_schema(category).names)
