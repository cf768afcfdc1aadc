"""The one batch format every data source produces (synthetic, Pascal3D+, ObjectNet3D, ...).

A batch is a ``dict[str, np.ndarray]`` with a leading batch axis B. Images are NHWC.

=================  ==================  =======  ==========================================
key                shape               dtype    meaning
=================  ==================  =======  ==========================================
image              (B, H, W, 3)        float32  RGB in [0, 1], object crop, long side = H
                                                 (= W), zero padded
angles             (B, 3)              float32  azimuth, elevation, tilt in degrees, the
                                                 Pascal3D+ convention of ``geometry``
keypoints          (B, N, 2)           float32  sparse keypoints (x, y) in crop pixels,
                                                 schema order of ``keypoints.get_schema``
keypoint_visible   (B, N)              bool     sparse keypoint annotated and visible
dense_keypoints    (B, D, 2)           float32  proxy-dense skeleton points (x, y)
dense_visible      (B, D)              bool     dense point valid (visible / not pruned)
instance           (B,)                int32    object instance id (-1 when unknown)
=================  ==================  =======  ==========================================

Pixel coordinates: x to the right, y down, the centre of the top-left pixel at (0.5, 0.5)
(so a pixel index i covers [i, i + 1)).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

REQUIRED_KEYS = (
    "image",
    "angles",
    "keypoints",
    "keypoint_visible",
    "dense_keypoints",
    "dense_visible",
    "instance",
)


def validate_batch(batch: Mapping[str, np.ndarray], *, source: str = "batch") -> None:
    """Raise ValueError naming the offending key when ``batch`` breaks the format above."""
    missing = [k for k in REQUIRED_KEYS if k not in batch]
    if missing:
        raise ValueError(f"{source}: missing keys {missing}; expected {list(REQUIRED_KEYS)}")
    image = np.asarray(batch["image"])
    if image.ndim != 4 or image.shape[-1] != 3:
        raise ValueError(f"{source}: 'image' must be (B, H, W, 3) NHWC RGB; got {image.shape}")
    b = image.shape[0]
    expect = {
        "angles": (b, 3),
        "keypoints": (b, None, 2),
        "keypoint_visible": (b, None),
        "dense_keypoints": (b, None, 2),
        "dense_visible": (b, None),
        "instance": (b,),
    }
    for key, shape in expect.items():
        got = np.shape(batch[key])
        if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
            raise ValueError(f"{source}: '{key}' must have shape {shape}; got {got}")
    if np.shape(batch["keypoints"])[1] != np.shape(batch["keypoint_visible"])[1]:
        raise ValueError(f"{source}: 'keypoints' and 'keypoint_visible' disagree on N")
    if np.shape(batch["dense_keypoints"])[1] != np.shape(batch["dense_visible"])[1]:
        raise ValueError(f"{source}: 'dense_keypoints' and 'dense_visible' disagree on D")
    for key in ("image", "angles"):
        if not np.all(np.isfinite(batch[key])):
            raise ValueError(f"{source}: '{key}' contains NaN or infinite values")
    for key, visible in (("keypoints", "keypoint_visible"), ("dense_keypoints", "dense_visible")):
        if not np.all(np.isfinite(np.asarray(batch[key])[np.asarray(batch[visible], bool)])):
            raise ValueError(f"{source}: visible '{key}' contain NaN or infinite values")
