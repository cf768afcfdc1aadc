"""Object crops shared by synthetic renders and real datasets: boxes, crop + resize, dtypes.

Pixel coordinates follow ``mvkp_jax.data.batch``: x right, y down, pixel ``i`` covers
``[i, i + 1)`` so its centre is at ``i + 0.5``. Boxes are ``(x1, y1, x2, y2)`` in the same
continuous coordinates (pixel *edges*): a box covering pixels 3..7 is ``x1 = 3, x2 = 8``.

A crop maps the box onto an ``out_size`` square: the long side of the box is scaled to
``out_size`` and the short side is centred, with zeros on both sides (the authors'
"long side resized to 224, zero-padded"). Both image and keypoints go through the same
:class:`CropTransform`, so keypoints stay on the pixels they annotate.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from numpy.typing import ArrayLike

_INTERPOLATION = {
    "nearest": cv2.INTER_NEAREST,
    "linear": cv2.INTER_LINEAR,
    "cubic": cv2.INTER_CUBIC,
}

Box = tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class CropTransform:
    """Similarity ``xy_out = scale * xy_in + offset`` from image to crop pixels."""

    scale: float
    offset: tuple[float, float]

    def apply(self, xy: ArrayLike) -> np.ndarray:
        """Image pixels (..., 2) -> crop pixels (..., 2). NaNs stay NaN."""
        return np.asarray(xy, dtype=np.float64) * self.scale + np.asarray(self.offset)

    def invert(self, xy: ArrayLike) -> np.ndarray:
        """Crop pixels (..., 2) -> image pixels (..., 2)."""
        return (np.asarray(xy, dtype=np.float64) - np.asarray(self.offset)) / self.scale


def _check_box(box: ArrayLike) -> Box:
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise ValueError(f"box must be 4 finite numbers (x1, y1, x2, y2); got {box!r}")
    x1, y1, x2, y2 = (float(v) for v in b)
    if not (x2 > x1 and y2 > y1):
        raise ValueError(f"box must have x2 > x1 and y2 > y1; got {box!r}")
    return x1, y1, x2, y2


def box_from_mask(mask: ArrayLike) -> Box:
    """Tight box around the True pixels of ``mask`` (H, W), in pixel edges.

    Raises:
      ValueError: if ``mask`` is not 2-D or has no True pixel.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must have shape (H, W); got {m.shape}")
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    if rows.size == 0:
        raise ValueError("mask is empty: no foreground pixel to box")
    return float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)


def box_from_points(xy: ArrayLike, valid: ArrayLike | None = None) -> Box:
    """Tight box ``(min x, min y, max x, max y)`` of the valid points ``xy`` (N, 2).

    Args:
      xy: (N, 2) pixel coordinates.
      valid: (N,) bool, or None for "all finite points".
    Raises:
      ValueError: on bad shapes, or when fewer than one valid point remains, or when the
        valid points are collinear along an axis (zero-area box).
    """
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy must have shape (N, 2); got {pts.shape}")
    keep = np.all(np.isfinite(pts), axis=1)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != pts.shape[:1]:
            raise ValueError(f"valid must have shape ({pts.shape[0]},); got {v.shape}")
        keep &= v
    if not keep.any():
        raise ValueError("box_from_points: no valid point")
    lo, hi = pts[keep].min(axis=0), pts[keep].max(axis=0)
    return _check_box((lo[0], lo[1], hi[0], hi[1]))


def crop_transform(box: ArrayLike, out_size: int) -> CropTransform:
    """The transform that puts ``box`` centred in an ``out_size`` square, long side filling it."""
    if int(out_size) != out_size or out_size < 1:
        raise ValueError(f"out_size must be a positive integer; got {out_size!r}")
    x1, y1, x2, y2 = _check_box(box)
    scale = out_size / max(x2 - x1, y2 - y1)
    off_x = (out_size - scale * (x2 - x1)) / 2.0 - scale * x1
    off_y = (out_size - scale * (y2 - y1)) / 2.0 - scale * y1
    return CropTransform(float(scale), (float(off_x), float(off_y)))


def _window(image: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """``image[y0:y1, x0:x1]`` with zeros where the window leaves the image."""
    h, w = image.shape[:2]
    out = np.zeros((y1 - y0, x1 - x0) + image.shape[2:], dtype=image.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def _affine_index_matrix(ax: float, bx: float, ay: float, by: float) -> np.ndarray:
    """cv2 matrix for the continuous map ``X = a x + b`` (pixel centres at +0.5)."""
    return np.array(
        [[ax, 0.0, bx + 0.5 * ax - 0.5], [0.0, ay, by + 0.5 * ay - 0.5]], dtype=np.float64
    )


def crop_and_resize(
    image: ArrayLike,
    box: ArrayLike,
    out_size: int,
    keypoints: ArrayLike | None = None,
    *,
    interpolation: str = "linear",
    antialias: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, CropTransform]:
    """Crop ``box`` out of ``image``, scale its long side to ``out_size``, zero-pad to a square.

    The box may extend past the image; the missing part is zeros. Pixels of the output
    whose centres fall outside the box are zero. When shrinking (and ``antialias`` with a
    non-nearest interpolation) the window is first area-averaged close to the target size,
    so large real images do not alias.

    Args:
      image: (H, W, C) or (H, W) array, uint8, float or bool (bool goes through nearest).
      box: (x1, y1, x2, y2) in pixel edges.
      out_size: side of the square output.
      keypoints: optional (..., 2) pixel coordinates of ``image``.
      interpolation: "nearest", "linear" or "cubic".
      antialias: area-average before shrinking.
    Returns:
      crop (out_size, out_size[, C]) with the input dtype, keypoints (..., 2) float64 in
      crop pixels (None if not given) and the transform used.
    """
    if interpolation not in _INTERPOLATION:
        raise ValueError(f"interpolation must be one of {sorted(_INTERPOLATION)}; "
                         f"got {interpolation!r}")
    img = np.asarray(image)
    if img.ndim not in (2, 3):
        raise ValueError(f"image must have shape (H, W) or (H, W, C); got {img.shape}")
    is_bool = img.dtype == bool
    if is_bool:
        img, interpolation = img.astype(np.uint8), "nearest"
    transform = crop_transform(box, out_size)
    x1, y1, x2, y2 = _check_box(box)
    s = transform.scale
    wx0, wy0 = math.floor(x1), math.floor(y1)
    window = _window(img, wx0, wy0, math.ceil(x2), math.ceil(y2))
    # Window pixels -> output: X = s * (x_window + wx0) + offset, then any pre-shrink.
    sx = sy = 1.0
    if antialias and interpolation != "nearest" and s < 1.0:
        wh, ww = window.shape[:2]
        nw, nh = max(1, round(ww * s)), max(1, round(wh * s))
        window = cv2.resize(window, (nw, nh), interpolation=cv2.INTER_AREA)
        sx, sy = nw / ww, nh / wh
    matrix = _affine_index_matrix(
        s / sx, s * wx0 + transform.offset[0], s / sy, s * wy0 + transform.offset[1]
    )
    out = cv2.warpAffine(
        window, matrix, (out_size, out_size), flags=_INTERPOLATION[interpolation],
        borderMode=cv2.BORDER_REPLICATE,
    )
    if out.ndim < img.ndim:  # cv2 drops a single channel axis
        out = out[..., None]
    centres = np.arange(out_size) + 0.5
    (bx1, by1), (bx2, by2) = transform.apply([[x1, y1], [x2, y2]])
    outside = ((centres < by1) | (centres >= by2))[:, None] | (
        (centres < bx1) | (centres >= bx2))[None, :]
    out[outside] = 0
    if is_bool:
        out = out.astype(bool)
    kp = None if keypoints is None else transform.apply(keypoints)
    return out, kp, transform


def to_float_image(image: ArrayLike) -> np.ndarray:
    """Any common image layout -> (H, W, 3) float32 RGB in [0, 1].

    uint8 is divided by 255, uint16 by 65535, floats are taken as already in [0, 1].
    Grayscale (H, W) or (H, W, 1) is repeated to RGB; RGBA drops its alpha channel.

    Raises:
      ValueError: naming the shape or dtype when neither fits.
    """
    img = np.asarray(image)
    if img.dtype == np.uint8:
        out = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        out = img.astype(np.float32) / 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        out = img.astype(np.float32)
    else:
        raise ValueError(f"image dtype must be uint8, uint16 or float; got {img.dtype}")
    if out.ndim == 2:
        out = out[..., None]
    if out.ndim != 3 or out.shape[-1] not in (1, 3, 4):
        raise ValueError(f"image must have shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4); "
                         f"got {img.shape}")
    if out.shape[-1] == 1:
        out = np.repeat(out, 3, axis=-1)
    return np.ascontiguousarray(out[..., :3])
