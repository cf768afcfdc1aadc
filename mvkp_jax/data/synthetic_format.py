"""The on-disk format of a synthetic set (``synthetic.generate`` writes it) and its loader.

On-disk format (``FORMAT_VERSION`` 3; 2 had untextured parts and no
``test_appearance``, 1 no ``test_ood``) of a directory DIR::

  DIR/meta.json          category, image_size, seed, num_images, num_instances,
                         views_per_instance, test_views_per_instance (of the scoring
                         splits; absent before it), per-split counts, format_version, the
                         generation config, "complete", "held_out_styles" and each
                         instance's parameters
  DIR/images/000000.png  RGB crops, image_size x image_size
  DIR/annotations.npz    one entry per image, in file order:
      filename (B,) str, angles (B, 3) f32 degrees (geometry convention), distance (B,) f32,
      box (B, 4) f32 crop box (x1, y1, x2, y2) in render pixels, keypoints (B, N, 2) f32
      and dense_keypoints (B, D, 2) f32 crop pixels (centres at +0.5),
      keypoint_visible (B, N) bool, dense_visible (B, D) bool, surface_keypoints (B, S, 2)
      f32 and surface_visible (B, S) bool (``dense_surface``: the template's surface points
      carried onto the instance; not visible where it has no counterpart), instance (B,) int32,
      split (B,) str in ALL_SPLITS, occluded (B,) bool, truncated (B,) bool, category () str.

A set is complete once ``annotations.npz`` exists (generation writes it last);
``load_synthetic`` opens one split of it. Reading needs no renderer.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mvkp_jax.data.batch import validate_batch

FORMAT_VERSION = 3
SPLITS = ("train", "val", "test")  # the in-family splits
EXTRA_SPLITS = ("test_ood", "test_appearance")  # optional shifted test splits (``synthetic``)
ALL_SPLITS = SPLITS + EXTRA_SPLITS
ANNOTATION_KEYS = ("filename", "angles", "distance", "box", "keypoints", "keypoint_visible",
                   "dense_keypoints", "dense_visible", "surface_keypoints", "surface_visible",
                   "instance", "split", "occluded", "truncated", "category")


class SyntheticDataset:
    """One split of a generated set; NumPy batches in the ``batch.py`` format.

    Attributes:
      root: the set's directory. category, image_size: from its meta.json.
      annotations: the split's annotation arrays (``ANNOTATION_KEYS``), file order.
    """

    def __init__(self, root: Path, meta: dict[str, Any], annotations: dict[str, np.ndarray],
                 cache_images: bool = False):
        self.root, self.meta, self.annotations = root, meta, annotations
        self.category, self.image_size = meta["category"], int(meta["image_size"])
        self._cache = self._read(np.arange(len(self))) if cache_images else None

    def __len__(self) -> int:
        return len(self.annotations["filename"])

    @property
    def instances(self) -> np.ndarray:
        """The distinct instance ids of this split."""
        return np.unique(self.annotations["instance"])

    def _read(self, indices: np.ndarray) -> np.ndarray:
        out = np.empty((len(indices), self.image_size, self.image_size, 3), np.uint8)
        for j, i in enumerate(indices):
            path = self.root / "images" / str(self.annotations["filename"][i])
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None or img.shape != out.shape[1:]:
                raise ValueError(f"missing or unreadable image {path} (expected "
                                 f"{self.image_size}x{self.image_size} RGB)")
            out[j] = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return out

    def batch(self, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        """The batch of split-relative ``indices`` (B,): images NHWC float32 in [0, 1]."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1 or (idx.size and (idx.min() < -len(self) or idx.max() >= len(self))):
            raise ValueError(f"indices must be a 1-D array in [0, {len(self)}); got {indices!r}")
        pixels = self._cache[idx] if self._cache is not None else self._read(idx)
        a = self.annotations
        out = {"image": pixels.astype(np.float32) / 255.0}
        for key in ("angles", "keypoints", "keypoint_visible", "dense_keypoints",
                    "dense_visible", "surface_keypoints", "surface_visible", "instance"):
            out[key] = a[key][idx]
        validate_batch(out, source=f"synthetic set {self.root}")
        return out

    def iterate(self, batch_size: int, *, seed: int = 0, shuffle: bool = True,
                epochs: int | None = None, drop_remainder: bool = True
                ) -> Iterator[dict[str, np.ndarray]]:
        """Batches over ``epochs`` (None: forever); epoch e shuffles with ``(seed, e)``."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1; got {batch_size}")
        if drop_remainder and batch_size > len(self):
            raise ValueError(f"batch_size {batch_size} exceeds the split's {len(self)} images")
        epoch = 0
        while epochs is None or epoch < epochs:
            order = (np.random.default_rng([seed, epoch]).permutation(len(self)) if shuffle
                     else np.arange(len(self)))
            stop = len(order) - batch_size + 1 if drop_remainder else len(order)
            for start in range(0, max(stop, 0), batch_size):
                yield self.batch(order[start:start + batch_size])
            epoch += 1


def load_synthetic(root: str | Path, split: str = "train", *,
                   cache_images: bool = False) -> SyntheticDataset:
    """Open a set written by ``generate``; ``split`` in ``ALL_SPLITS`` or "all" (a split
    the set was not generated with is empty).

    Raises:
      FileNotFoundError: naming the missing meta or annotation file (an incomplete run:
        re-run generation to resume it).
      ValueError: naming the corrupt file, or for an unknown split.
    """
    root = Path(root)
    if split not in ALL_SPLITS + ("all",):
        raise ValueError(f"split must be one of {ALL_SPLITS + ('all',)}; got {split!r}")
    meta_path, ann_path = root / "meta.json", root / "annotations.npz"
    if not meta_path.exists():
        raise FileNotFoundError(f"{meta_path} not found: not a synthetic set")
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError as e:
        raise ValueError(f"corrupt meta file {meta_path}: {e}") from e
    if not ann_path.exists():
        raise FileNotFoundError(f"{ann_path} not found: generation did not finish; re-run "
                                f"it with the same arguments to resume")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{meta_path}: format_version {meta.get('format_version')!r}, "
                         f"expected {FORMAT_VERSION}: written by another version of the "
                         f"generator; regenerate it (overwrite=True or a new directory)")
    try:
        with np.load(ann_path, allow_pickle=False) as z:
            ann = {k: z[k] for k in ANNOTATION_KEYS}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise ValueError(f"corrupt annotation file {ann_path}: {e}") from e
    n = len(ann["filename"])
    if n != meta.get("num_images") or any(len(ann[k]) != n for k in ANNOTATION_KEYS[:-1]):
        raise ValueError(f"corrupt annotation file {ann_path}: arrays disagree with "
                         f"{meta.get('num_images')} images")
    keep = np.ones(n, bool) if split == "all" else ann["split"] == split
    subset = {k: (v if k == "category" else v[keep]) for k, v in ann.items()}
    return SyntheticDataset(root, meta, subset, cache_images)
