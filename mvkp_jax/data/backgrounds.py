"""Procedural backgrounds, clutter and occluders for the synthetic "real-like" images.

Backgrounds are drawn from several families so that no single texture statistic gives
the object away: two-colour gradients, multi-scale smooth noise, stripes, checkers and
tiles, wood-like planks, random photographs, each optionally overlaid with clutter shapes.
Photographs (random crops, scales, flips and colour shifts) come from a user's folder
(``PhotoPool``) or, by default, from the sample photographs that ship inside the
scikit-image wheel (``bundled_photos``; nothing is downloaded): most of them for the
ordinary splits, a few held out for the appearance-shift test split. Occluders are shapes
filled with the same generators, placed over part of the object's box.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

KINDS = ("gradient", "noise", "stripes", "checker", "planks", "photo")
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
# scikit-image's bundled sample photographs (skimage/data in its wheel) used as
# backgrounds; the held-out ones appear only in the appearance-shift split. (page.png is
# left out: libpng warns about its colour profile on every decode.)
BUNDLED_PHOTOS = ("astronaut.png", "brick.png", "camera.png", "grass.png", "gravel.png",
                  "motorcycle_left.png", "motorcycle_right.png", "coins.png", "text.png",
                  "clock_motion.png", "moon.png", "hubble_deep_field.jpg")
BUNDLED_HELD_OUT_PHOTOS = ("coffee.png", "rocket.jpg", "chelsea.png")


def _color(rng: np.random.Generator) -> np.ndarray:
    """A random RGB colour (3,) in [0, 255], biased to the muted colours of indoor scenes."""
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(0, 160), rng.uniform(30, 250)]]])
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def _gradient(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    ang = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = (np.cos(ang) * xx / w + np.sin(ang) * yy / h)
    t = (t - t.min()) / max(float(np.ptp(t)), 1e-6)
    return _color(rng) * (1 - t[..., None]) + _color(rng) * t[..., None]


def smooth_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 4) -> np.ndarray:
    """Multi-scale value noise (H, W) float32 in [0, 1]."""
    out = np.zeros((h, w), np.float32)
    total = 0.0
    for o in range(octaves):
        cells = 2 ** (o + 1)
        grid = rng.random((cells + 1, cells + 1)).astype(np.float32)
        amp = 0.55 ** o
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
    out /= total
    return np.clip((out - out.min()) / max(float(np.ptp(out)), 1e-6), 0, 1)


def _noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    n = smooth_noise(rng, h, w, int(rng.integers(2, 6)))[..., None]
    return _color(rng) * (1 - n) + _color(rng) * n


def _stripes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    ang = rng.uniform(0, np.pi)
    period = rng.uniform(6, 60)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = (np.cos(ang) * xx + np.sin(ang) * yy) / period
    s = (np.sin(2 * np.pi * t) > rng.uniform(-0.5, 0.5)).astype(np.float32)[..., None]
    return _color(rng) * (1 - s) + _color(rng) * s


def _checker(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    cell = rng.uniform(8, 80)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    # A shear makes the tiles read as a floor seen at an angle.
    xx = xx + rng.uniform(-0.8, 0.8) * yy
    c = ((np.floor(xx / cell) + np.floor(yy / (cell * rng.uniform(0.4, 1.0)))) % 2)[..., None]
    img = _color(rng) * (1 - c) + _color(rng) * c
    grout = ((xx % cell) < 1.5) | ((yy % cell) < 1.5)
    img[grout] *= 0.7
    return img


def _planks(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    width = rng.uniform(10, 50)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    base = _color(rng) * np.array([1.0, 0.8, 0.6], np.float32)
    plank = np.floor(yy / width)
    grain = smooth_noise(rng, h, w // 8 + 1, 3)
    grain = cv2.resize(grain, (w, h))
    shade = 0.75 + 0.25 * np.sin(plank * 12.9898) ** 2 + 0.2 * (grain - 0.5)
    img = base * shade[..., None]
    img[(yy % width) < 1.5] *= 0.5
    return img


def _clutter(rng: np.random.Generator, img: np.ndarray, count: int) -> None:
    """Draw ``count`` random shapes (rectangles, ellipses, polygons, lines) in place."""
    h, w = img.shape[:2]
    for _ in range(count):
        col = tuple(float(c) for c in _color(rng))
        kind = int(rng.integers(0, 4))
        cx, cy = int(rng.uniform(0, w)), int(rng.uniform(0, h))
        sx, sy = int(rng.uniform(0.05, 0.4) * w), int(rng.uniform(0.05, 0.4) * h)
        if kind == 0:
            cv2.rectangle(img, (cx - sx // 2, cy - sy // 2), (cx + sx // 2, cy + sy // 2), col, -1)
        elif kind == 1:
            cv2.ellipse(img, (cx, cy), (max(sx // 2, 1), max(sy // 2, 1)),
                        rng.uniform(0, 180), 0, 360, col, -1)
        elif kind == 2:
            pts = np.stack([cx + rng.uniform(-sx, sx, 5), cy + rng.uniform(-sy, sy, 5)], -1)
            cv2.fillPoly(img, [cv2.convexHull(pts.astype(np.int32))], col)
        else:
            cv2.line(img, (cx, cy), (int(rng.uniform(0, w)), int(rng.uniform(0, h))), col,
                     int(rng.integers(1, max(2, w // 30))))


class PhotoPool:
    """Background photographs from a directory (recursively), decoded lazily and cached.

    Raises:
      FileNotFoundError: if ``directory`` does not exist.
      ValueError: if it holds no image files.
    """

    def __init__(self, directory: str | Path, max_cached: int = 64, max_side: int = 640,
                 names: Sequence[str] | None = None):
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise FileNotFoundError(f"backgrounds_dir {self.directory} is not a directory")
        if names is not None:  # exactly these files of the directory
            self.paths = [self.directory / n for n in names]
            missing = [str(p) for p in self.paths if not p.is_file()]
            if missing:
                raise FileNotFoundError(f"background photos not found: {missing}")
        else:
            self.paths = sorted(p for p in self.directory.rglob("*")
                                if p.suffix.lower() in PHOTO_SUFFIXES)
        if not self.paths:
            raise ValueError(f"backgrounds_dir {self.directory} holds no images "
                             f"({', '.join(PHOTO_SUFFIXES)})")
        self._cache: dict[int, np.ndarray] = {}
        self._max_cached, self._max_side = max_cached, max_side

    def _get(self, i: int) -> np.ndarray:
        if i not in self._cache:
            img = cv2.imread(str(self.paths[i]), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"cannot decode background photo {self.paths[i]}")
            s = self._max_side / max(img.shape[:2])
            if s < 1:
                img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            if len(self._cache) >= self._max_cached:
                self._cache.pop(next(iter(self._cache)))
            self._cache[i] = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return self._cache[i]

    def sample(self, rng: np.random.Generator, h: int, w: int) -> np.ndarray:
        """A random crop of a random photo, resized to (h, w, 3) float32 in [0, 255]."""
        img = self._get(int(rng.integers(len(self.paths))))
        ih, iw = img.shape[:2]
        frac = rng.uniform(0.4, 1.0)
        ch, cw = max(1, int(ih * frac)), max(1, int(iw * frac))
        y0, x0 = int(rng.integers(0, ih - ch + 1)), int(rng.integers(0, iw - cw + 1))
        crop = img[y0:y0 + ch, x0:x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        return cv2.resize(np.ascontiguousarray(crop), (w, h)).astype(np.float32)


def bundled_photos(held_out: bool = False) -> PhotoPool:
    """The photographs shipped in the scikit-image wheel (``BUNDLED_PHOTOS``, or with
    ``held_out`` the disjoint ``BUNDLED_HELD_OUT_PHOTOS``); read from the installed
    package, never downloaded.

    Raises:
      ImportError: if scikit-image is not installed (a dependency of mvkp_jax).
    """
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("the default photo backgrounds are scikit-image's bundled sample "
                          "images: pip install scikit-image (or pass backgrounds_dir)")
    data = Path(list(spec.submodule_search_locations)[0]) / "data"
    return PhotoPool(data, names=BUNDLED_HELD_OUT_PHOTOS if held_out else BUNDLED_PHOTOS)


def _color_shift(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    """Photographs under other white balance, exposure and saturation (float RGB)."""
    img = img * rng.uniform(0.8, 1.2, 3).astype(np.float32) * np.float32(rng.uniform(0.7, 1.2))
    grey = img.mean(axis=-1, keepdims=True)
    sat = 0.0 if rng.random() < 0.15 else rng.uniform(0.6, 1.3)
    return grey + np.float32(sat) * (img - grey)


_GENERATORS = {"gradient": _gradient, "noise": _noise, "stripes": _stripes,
               "checker": _checker, "planks": _planks}


def random_background(rng: np.random.Generator, h: int, w: int,
                      photos: PhotoPool | None = None,
                      kinds: Sequence[str] | None = None) -> np.ndarray:
    """A random background (H, W, 3) uint8 RGB.

    Args:
      rng: random generator.
      h, w: size in pixels.
      photos: optional photo pool; with one, about half the backgrounds are photos.
      kinds: restrict to these generator names (``KINDS``); default all available.
    """
    names = list(kinds) if kinds is not None else [k for k in KINDS if k != "photo"]
    bad = [k for k in names if k not in KINDS]
    if bad or not names:
        raise ValueError(f"kinds must be a non-empty subset of {KINDS}; got {kinds!r}")
    if names == ["photo"] and photos is None:
        raise ValueError("kinds=['photo'] needs a photo pool (photos=None)")
    only_photos = names == ["photo"]
    if photos is not None and (kinds is None or "photo" in names) and (
            only_photos or rng.random() < 0.5):
        img = _color_shift(rng, photos.sample(rng, h, w))
    else:
        procedural = [k for k in names if k != "photo"] or ["noise"]
        img = _GENERATORS[str(rng.choice(procedural))](rng, h, w).astype(np.float32)
    if rng.random() < 0.6:
        _clutter(rng, img, int(rng.integers(1, 12)))
    if rng.random() < 0.5:  # defocus: backgrounds are rarely as sharp as the object
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 3.0))
    # Large-scale illumination falloff.
    img *= (0.6 + 0.5 * smooth_noise(rng, h, w, 2))[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def random_occluder(rng: np.random.Generator, box: Sequence[float], h: int, w: int,
                    photos: PhotoPool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A shape over part of ``box`` (x1, y1, x2, y2): (mask (H, W) bool, fill (H, W, 3) uint8).

    The shape covers roughly 10-45% of the box: it is placed on a random side of the box
    and reaches in from there, as furniture in front of the object would.
    """
    x1, y1, x2, y2 = (float(v) for v in box)
    bw, bh = x2 - x1, y2 - y1
    mask = np.zeros((h, w), np.uint8)
    side = int(rng.integers(4))
    depth = rng.uniform(0.2, 0.5)
    span = rng.uniform(0.3, 1.0)
    if side in (0, 1):  # left / right: reaches horizontally
        cx = x1 + depth * bw / 2 if side == 0 else x2 - depth * bw / 2
        cy = y1 + rng.uniform(0, 1) * bh
        half = (depth * bw, span * bh / 2)
    else:  # top / bottom
        cx = x1 + rng.uniform(0, 1) * bw
        cy = y2 - depth * bh / 2 if side == 3 else y1 + depth * bh / 2
        half = (span * bw / 2, depth * bh)
    kind = int(rng.integers(3))
    c = (int(cx), int(cy))
    ax = (max(int(half[0]), 2), max(int(half[1]), 2))
    if kind == 0:
        cv2.rectangle(mask, (c[0] - ax[0], c[1] - ax[1]), (c[0] + ax[0], c[1] + ax[1]), 1, -1)
    elif kind == 1:
        cv2.ellipse(mask, c, ax, 0, 0, 360, 1, -1)
    else:
        pts = np.stack([cx + rng.uniform(-1, 1, 6) * ax[0], cy + rng.uniform(-1, 1, 6) * ax[1]],
                       -1).astype(np.int32)
        cv2.fillPoly(mask, [cv2.convexHull(pts)], 1)
    fill = random_background(rng, h, w, photos)
    return mask.astype(bool), fill
