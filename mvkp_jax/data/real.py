"""Real-image datasets in the common batch format: one dataset and a registry of loaders.

Every loader (``pascal3d``, ``objectnet3d``, ``keypoint5``, and ``folder``: the user's own
labelled photos, ``mvkp_jax.data.folder``) returns a list of
:class:`~mvkp_jax.data.records.RealObject` in original-image coordinates;
:class:`RealDataset` turns them into the batch format of ``mvkp_jax.data.batch`` with the
same preprocessing as the synthetic data:
``preprocess.crop_and_resize`` to the object box (long side = ``image_size``, zero padded),
keypoints through the same transform, dense skeleton points by ``keypoints.densify`` and
``keypoints.prune_real_points``.

Pose-less samples (Keypoint-5, or objects kept with ``keep_without_pose``) carry angles
``(0, 0, 0)`` and ``has_pose=False``; batches hold the extra key ``has_pose`` (B,) bool so
pose losses and metrics can mask them out. Such sources are for descriptor training only.
"""

from __future__ import annotations

import os
from typing import Callable, Sequence

import cv2
import numpy as np

from mvkp_jax import keypoints as kp_lib
from mvkp_jax import preprocess
from mvkp_jax.data import folder, keypoint5, objectnet3d, pascal3d
from mvkp_jax.data.records import RealObject


def read_image(path: str | os.PathLike) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB; raises naming the file when unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"image missing or unreadable: {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class RealDataset:
    """Random access to preprocessed crops of real objects.

    Args:
      objects: the records (all of ``category``).
      category: our category name (sets the keypoint schema).
      image_size: side of the square crops.
    """

    def __init__(self, objects: Sequence[RealObject], category: str, image_size: int):
        if not objects:
            raise ValueError(f"no {category} objects to build a dataset from")
        wrong = {o.category for o in objects} - {category}
        if wrong:
            raise ValueError(f"objects of categories {sorted(wrong)} in a {category} dataset")
        self.objects = list(objects)
        self.category = category
        self.image_size = int(image_size)
        self.schema = kp_lib.get_schema(category)

    def __len__(self) -> int:
        return len(self.objects)

    def example(self, index: int) -> dict[str, np.ndarray]:
        """One object -> an unbatched example (the batch keys without the leading B axis)."""
        obj = self.objects[index]
        crop, xy, _ = preprocess.crop_and_resize(
            read_image(obj.image_path), obj.box, self.image_size, keypoints=obj.keypoints)
        inside = np.all((xy >= 0.0) & (xy < self.image_size), axis=-1)
        visible = obj.keypoint_visible & inside
        xy = np.where(visible[:, None], xy, 0.0)
        dense_xy, dense_valid = kp_lib.densify(self.schema, xy, visible)
        dense_valid = kp_lib.prune_real_points(self.schema, dense_xy, dense_valid, xy, visible)
        return {
            "image": preprocess.to_float_image(crop),
            "angles": np.asarray(obj.angles, dtype=np.float32),
            "keypoints": xy.astype(np.float32),
            "keypoint_visible": visible,
            "dense_keypoints": np.asarray(dense_xy, dtype=np.float32),
            "dense_visible": np.asarray(dense_valid, dtype=bool),
            "instance": np.int32(-1),
            "has_pose": np.bool_(obj.has_pose),
        }

    def batch(self, indices: Sequence[int]) -> dict[str, np.ndarray]:
        """Stack the examples at ``indices`` -> a batch dict (``batch`` format + has_pose)."""
        examples = [self.example(int(i)) for i in indices]
        return {k: np.stack([e[k] for e in examples]) for k in examples[0]}



def _load_pascal3d(root: str, category: str, split: str) -> list[RealObject]:
    return pascal3d.load_pascal3d(root, category, split)


def _load_objectnet3d(root: str, category: str, split: str) -> list[RealObject]:
    return objectnet3d.load_objectnet3d(root, category, split)


def _load_keypoint5(root: str, category: str, split: str) -> list[RealObject]:
    return keypoint5.load_keypoint5(root, category, split)


SOURCES: dict[str, Callable[[str, str, str], list[RealObject]]] = {
    "pascal3d": _load_pascal3d,
    "objectnet3d": _load_objectnet3d,
    "keypoint5": _load_keypoint5,
    "folder": folder.load_folder,
}


def make_source(source_name: str, root: str | os.PathLike, category: str, split: str,
                image_size: int) -> RealDataset:
    """The real dataset ``source_name`` ("pascal3d", "objectnet3d", "keypoint5", "folder")
    as batches.

    Splits: see each loader (Pascal3D+: train, val, pascal_val_easy, ...; ObjectNet3D:
    train, val, test; Keypoint-5: all, train, val; a folder: its ``split`` column).
    """
    if source_name not in SOURCES:
        raise ValueError(f"unknown data source {source_name!r}; expected one of "
                         f"{sorted(SOURCES)}")
    if not str(root):
        raise ValueError(f"data root is empty: {source_name} needs --config.data.root=DIR")
    return RealDataset(SOURCES[source_name](str(root), category, split), category, image_size)
