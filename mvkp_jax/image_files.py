"""Image files -> model-sized crops, one file at a time, naming the file in every error.

Each image is decoded in its own dtype, turned upright by its EXIF orientation (as image
viewers show it), cropped (to its box, or whole) and resized to the model's input size
before it is converted to float, so a large photo costs one decoded copy at a time, not a
float copy per image kept until its batch runs.

A box must have at least ``MIN_BOX_INSIDE`` of its area inside the image: a box mostly
outside would be predicted on zero padding, and one far larger than the image would
allocate its whole window. (This also bounds each side of a box at twice the image's.)
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from mvkp_jax import preprocess

# Below this side the encoder (a 7x7 stride-2 first layer, descriptor cells every 4 pixels)
# sees an upsampled blur with no structure at its scale: such a crop is refused, not guessed.
MIN_IMAGE_SIDE = 16
_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
MIN_BOX_INSIDE = 0.5  # share of a box's area that must lie inside its image
# Keeps depth and channels like IMREAD_UNCHANGED but, unlike it, applies the EXIF orientation
# (alpha is dropped, which read_image does anyway).
_IMREAD_FLAGS = cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR


class ImageError(ValueError):
    """One image cannot be used; the message names it."""


def check_image_side(height: float, width: float, name: str) -> None:
    """Raise ``ImageError`` when a crop's shorter side is below ``MIN_IMAGE_SIDE`` pixels."""
    if min(height, width) < MIN_IMAGE_SIDE:
        raise ImageError(f"{name}: {height:g}x{width:g} pixels is below the "
                         f"{MIN_IMAGE_SIDE}-pixel minimum side the encoder can use")


def read_image(path: str | Path) -> np.ndarray:
    """Decode an image file: (H, W, 3) RGB in its stored dtype (uint8, uint16 or float).

    The EXIF orientation is applied; grey images are repeated to RGB and alpha is dropped.
    Raises ``ImageError`` (naming the file) for a missing file, or one that is not a
    decodable image or has an unsupported dtype or layout.
    """
    if not os.path.isfile(path):  # before OpenCV, which would log its own warning
        what = "a directory" if os.path.isdir(path) else "no such file"
        raise ImageError(f"{path}: {what}")
    image = cv2.imread(str(path), _IMREAD_FLAGS)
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


def inside_fraction(box: Sequence[float], height: int, width: int) -> float:
    """Share of ``box`` (x1, y1, x2, y2, x2 > x1, y2 > y1) that lies inside a
    ``height`` x ``width`` image, in [0, 1]."""
    x1, y1, x2, y2 = box
    inside_w = max(0.0, min(x2, width) - max(x1, 0.0))
    inside_h = max(0.0, min(y2, height) - max(y1, 0.0))
    return inside_w * inside_h / ((x2 - x1) * (y2 - y1))


def check_box(box: object, height: int, width: int, name: str) -> tuple[float, ...]:
    """``box`` as 4 floats (x1, y1, x2, y2), or ``ImageError`` naming ``name`` when it is
    not 4 finite numbers with x2 > x1 and y2 > y1, or when less than ``MIN_BOX_INSIDE`` of
    it lies inside the ``height`` x ``width`` image."""
    try:  # a string would iterate as its characters: "1234" is not a box
        values = () if isinstance(box, (str, bytes, Mapping)) else tuple(float(v) for v in box)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values) \
            or values[2] <= values[0] or values[3] <= values[1]:
        raise ImageError(f"{name}: box must be [x1, y1, x2, y2] with x2 > x1 and "
                         f"y2 > y1; got {box!r}")
    share = inside_fraction(values, height, width)
    if share < MIN_BOX_INSIDE:
        raise ImageError(f"{name}: box {list(box)} has {share:.0%} of its area inside the "
                         f"{width}x{height} image; at least {MIN_BOX_INSIDE:.0%} must be")
    return values


def match_boxes(paths: Sequence[str], boxes: Mapping[str, object]
                ) -> tuple[dict[str, object], list[str]]:
    """Assign each key of ``boxes`` to images of ``paths``: by resolved path (so
    ``./a.png`` and ``/abs/a.png`` are one file), else by file name when exactly one image
    has it.

    Returns ({path: box} for the images that have one, the keys that matched no image or
    whose file name is shared by several images).
    """
    by_real: dict[str, list[str]] = {}
    by_name: dict[str, list[str]] = {}
    for path in paths:
        by_real.setdefault(os.path.realpath(path), []).append(path)
        by_name.setdefault(Path(path).name, []).append(path)
    matched: dict[str, object] = {}
    unmatched = []
    for key in sorted(boxes, key=lambda k: (Path(k).name == k, k)):  # full paths first
        images = by_real.get(os.path.realpath(key)) if key else None
        if images is None:
            named = by_name.get(Path(key).name, [])
            images = named if len(named) == 1 and named[0] not in matched else None
        if images is None:
            unmatched.append(key)
            continue
        for path in images:
            matched.setdefault(path, boxes[key])
    return matched, unmatched


def load_crop(path: str | Path, box: Sequence[float] | None, size: int) -> np.ndarray:
    """The crop of ``path`` that the model takes: (size, size, 3) float32 in [0, 1].

    ``box`` (x1, y1, x2, y2) pixels of the upright image is cut out first (``check_box``);
    without one the whole image is used. Either way the long side is scaled to ``size`` and
    the rest zero padded, as in training.
    """
    image = read_image(path)
    h, w = image.shape[:2]
    if box is None:
        box = (0.0, 0.0, float(w), float(h))
    else:
        box = check_box(box, h, w, str(path))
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
