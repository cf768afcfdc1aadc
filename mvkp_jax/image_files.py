"""Image files -> model-sized crops, one file at a time, naming the file in every error.

Each image is decoded in its own dtype, cropped (to its box, or whole) and resized to the
model's input size before it is converted to float, so a large photo costs one decoded copy
at a time, not a float copy per image kept until its batch runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from mvkp_jax import preprocess

# Below this side the encoder (a 7x7 stride-2 first layer, descriptor cells every 4 pixels)
# sees an upsampled blur with no structure at its scale: such a crop is refused, not guessed.
MIN_IMAGE_SIDE = 16
_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)


class ImageError(ValueError):
    """One image cannot be used; the message names it."""


def check_image_side(height: float, width: float, name: str) -> None:
    """Raise ``ImageError`` when a crop's shorter side is below ``MIN_IMAGE_SIDE`` pixels."""
    if min(height, width) < MIN_IMAGE_SIDE:
        raise ImageError(f"{name}: {height:g}x{width:g} pixels is below the "
                         f"{MIN_IMAGE_SIDE}-pixel minimum side the encoder can use")


def read_image(path: str | Path) -> np.ndarray:
    """Decode an image file: (H, W, 3) RGB in its stored dtype (uint8, uint16 or float).

    Grey images are repeated to RGB and alpha is dropped. Raises ``ImageError`` (naming the
    file) for a file that is not a decodable image or has an unsupported dtype or layout.
    """
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(f"{path}: not a decodable image")
    if image.dtype not in _DTYPES:
        raise ImageError(f"{path}: pixel type {image.dtype} is not supported (uint8, uint16 "
                         "or float)")
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4):
        raise ImageError(f"{path}: expected a grey, RGB or RGBA image; got shape {image.shape}")
    if image.shape[2] == 1:
        return np.repeat(image, 3, axis=2)
    return cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2RGB)


def load_crop(path: str | Path, box: Sequence[float] | None, size: int) -> np.ndarray:
    """The crop of ``path`` that the model takes: (size, size, 3) float32 in [0, 1].

    ``box`` (x1, y1, x2, y2) pixels is cut out first; without one the whole image is used.
    Either way the long side is scaled to ``size`` and the rest zero padded, as in training.
    """
    image = read_image(path)
    h, w = image.shape[:2]
    if box is None:
        box = (0.0, 0.0, float(w), float(h))
    else:
        try:
            box = tuple(float(v) for v in box)
        except (TypeError, ValueError):
            box = ()
        if len(box) != 4 or not all(math.isfinite(v) for v in box) \
                or box[2] <= box[0] or box[3] <= box[1]:
            raise ImageError(f"{path}: box must be [x1, y1, x2, y2] with x2 > x1 and "
                             f"y2 > y1; got {box!r}")
    check_image_side(box[3] - box[1], box[2] - box[0], str(path))
    if np.issubdtype(image.dtype, np.floating):
        finite = np.isfinite(image)
        if not finite.all():
            raise ImageError(f"{path}: {int((~finite).sum())} NaN or infinite pixel values")
        low, high = float(image.min()), float(image.max())
        if low < -1e-3 or high > 1 + 1e-3:
            raise ImageError(f"{path}: float pixels must be in [0, 1]; got [{low:g}, {high:g}]")
    crop, _, _ = preprocess.crop_and_resize(image, box, size)
    return preprocess.to_float_image(crop)
