"""A synthetic set's on-disk format, written here by hand, and its loader (no renderer)."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from mvkp_jax.data import synthetic, synthetic_format
from mvkp_jax.data.synthetic_format import ANNOTATION_KEYS, FORMAT_VERSION, load_synthetic

SIZE, N, D, S = 16, 3, 2, 4


def _write_set(root, splits=("train", "train", "val", "test", "test_ood"),
               format_version=FORMAT_VERSION):
    """A set of len(splits) images in the documented format; image i is filled with 10 i."""
    (root / "images").mkdir(parents=True)
    b = len(splits)
    for i in range(b):
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"),
                    np.full((SIZE, SIZE, 3), 10 * i, np.uint8))
    rng = np.random.default_rng(0)
    arrays = {
        "filename": np.array([f"{i:06d}.png" for i in range(b)]),
        "angles": rng.uniform(0, 40, (b, 3)).astype(np.float32),
        "distance": np.full(b, 2.0, np.float32),
        "box": np.tile(np.array([0, 0, 32, 32], np.float32), (b, 1)),
        "keypoints": rng.uniform(1, SIZE - 1, (b, N, 2)).astype(np.float32),
        "keypoint_visible": np.ones((b, N), bool),
        "dense_keypoints": rng.uniform(1, SIZE - 1, (b, D, 2)).astype(np.float32),
        "dense_visible": np.ones((b, D), bool),
        "surface_keypoints": rng.uniform(1, SIZE - 1, (b, S, 2)).astype(np.float32),
        "surface_visible": np.ones((b, S), bool),
        "instance": np.arange(b, dtype=np.int32) // 2,
        "split": np.array(splits),
        "occluded": np.zeros(b, bool), "truncated": np.zeros(b, bool),
        "category": np.array("chair"),
    }
    assert set(arrays) == set(ANNOTATION_KEYS)
    np.savez(root / "annotations.npz", **arrays)
    (root / "meta.json").write_text(json.dumps({
        "category": "chair", "image_size": SIZE, "num_images": b,
        "format_version": format_version, "complete": True}))
    return arrays


def test_a_hand_written_set_loads_by_split(tmp_path):
    arrays = _write_set(tmp_path)
    train = load_synthetic(tmp_path, "train")
    assert (len(train), train.category, train.image_size) == (2, "chair", SIZE)
    batch = train.batch([1, 0])
    assert batch["image"].shape == (2, SIZE, SIZE, 3) and batch["image"].dtype == np.float32
    np.testing.assert_allclose(batch["image"][:, 0, 0, 0], [10 / 255, 0.0])
    np.testing.assert_array_equal(batch["keypoints"], arrays["keypoints"][[1, 0]])
    assert len(load_synthetic(tmp_path, "test_ood")) == 1
    assert len(load_synthetic(tmp_path, "test_appearance")) == 0  # not generated: empty
    assert len(load_synthetic(tmp_path, "all")) == 5
    cached = load_synthetic(tmp_path, "all", cache_images=True)
    np.testing.assert_array_equal(cached.batch([4])["image"], load_synthetic(
        tmp_path, "all").batch([4])["image"])
    epochs = list(load_synthetic(tmp_path, "all").iterate(2, shuffle=False, epochs=1))
    assert len(epochs) == 2  # 5 images, batches of 2, remainder dropped


def test_the_loader_refuses_bad_sets(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a synthetic set"):
        load_synthetic(tmp_path / "missing")
    _write_set(tmp_path / "old", format_version=FORMAT_VERSION - 1)
    with pytest.raises(ValueError, match="format_version"):
        load_synthetic(tmp_path / "old")
    _write_set(tmp_path / "unfinished")
    (tmp_path / "unfinished" / "annotations.npz").unlink()
    with pytest.raises(FileNotFoundError, match="generation did not finish"):
        load_synthetic(tmp_path / "unfinished")
    _write_set(tmp_path / "ok")
    with pytest.raises(ValueError, match="split must be one of"):
        load_synthetic(tmp_path / "ok", "training")


def test_reading_imports_no_renderer_and_the_old_path_still_works():
    code = ("import sys; import mvkp_jax.data.synthetic_format; "
            "assert 'pyrender' not in sys.modules and 'mvkp_jax.render' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    for name in ("load_synthetic", "SyntheticDataset", "FORMAT_VERSION", "ANNOTATION_KEYS",
                 "SPLITS", "EXTRA_SPLITS", "ALL_SPLITS"):
        assert getattr(synthetic, name) is getattr(synthetic_format, name)
