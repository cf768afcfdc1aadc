"""Stage 2 with a frozen encoder on cached descriptor maps.

With the descriptor network frozen (the authors' stage 2), neither the query descriptor maps
nor the template keypoint descriptors change during training. So each pose-labelled image is
encoded once, and a train step runs only the correspondence maps and the pose network.

Augmentation stays, drawn ahead of time: the cache holds K copies of every image's map,
copy 0 from the clean image and copies 1..K-1 from independent draws of the stage's
augmentation (colour scaling, down-up resizing; ``train.augment``). Each training example
picks one copy at random. With K = 1 there is no augmentation. With the mirror flip on
(``data.augment.flip_prob``), each image of copies 1..K-1 is mirrored with that probability
before it is encoded, and the cache holds each copy's labels, (K, n, 3), mirrored to match.

Maps are stored as float16: the descriptors are unit-norm (entries in [-1, 1]), where
float16's rounding (<= 2^-11 relative) moves the correspondence logits by ~1e-3 of their
range; ``tests/test_feature_cache.py`` bounds the effect on the pose logits.

With ``pose.finetune_encoder_from`` set (the layers from that one on trained in stage 2,
those below frozen), the cache holds the frozen part's output, the trained part's input, and a
step runs the trained layers on it (``make_cached_pose_loss_fn``).

The cache lives in ``<workdir>/cache/`` under a key hashed from everything it depends on:
the encoder's parameters and batch statistics, the template descriptors, the images and
angles, the image size, K, the augmentation settings and the seed. Any change gives a new
key, so a stale cache is never read; a cache file that does not load is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging
from flax import nnx

from mvkp_jax import atomic
from mvkp_jax import workdir as wd
from mvkp_jax.batching import map_batches
from mvkp_jax.data.sampling import Dataset, indices_for_step
from mvkp_jax.geometry import mirror_angles
from mvkp_jax.train.augment import augment_images
from mvkp_jax.train.pose import encode_with_templates

DTYPES = {"float16": np.float16, "bfloat16": jnp.bfloat16, "float32": np.float32}


def _update(h, array) -> None:
    a = np.ascontiguousarray(np.asarray(array))
    h.update(str((a.dtype.str, a.shape)).encode())
    h.update(a.tobytes())


def tree_digest(tree) -> str:
    """sha256 of every leaf of a pytree (arrays by dtype, shape and bytes), in path order."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        h.update(jax.tree_util.keystr(path).encode())
        _update(h, leaf)
    return h.hexdigest()


def dataset_digest(dataset: Dataset, chunk: int = 512) -> tuple[str, dict[str, np.ndarray]]:
    """(sha256 of every image and angle, the arrays themselves) of a pose dataset."""
    h = hashlib.sha256()
    images, angles = [], []
    for start in range(0, len(dataset), chunk):
        batch = dataset.batch(np.arange(start, min(start + chunk, len(dataset))))
        _update(h, batch["image"])
        _update(h, batch["angles"])
        images.append(batch["image"])
        angles.append(batch["angles"])
    return h.hexdigest(), {"image": np.concatenate(images), "angles": np.concatenate(angles)}


def cache_key(*, encoder_state, template_desc, data_digest: str, image_size: int, copies: int,
              augment: Mapping[str, Any] | None, seed: int, dtype: str,
              flip_prob: float = 0.0, layer: str = "") -> str:
    """The name of the cache of these inputs: any change to one gives another key."""
    h = hashlib.sha256()
    h.update(tree_digest(encoder_state).encode())
    if template_desc is not None:  # None: a partly trained encoder caches no descriptors
        _update(h, template_desc)
    fields = {"data": data_digest, "image_size": int(image_size), "copies": int(copies),
              "seed": int(seed), "dtype": dtype,
              "augment": {k: list(v) if isinstance(v, (tuple, list)) else v
                          for k, v in sorted((augment or {}).items())}}
    if flip_prob > 0:  # absent when off, so the caches built before the flip keep their keys
        fields["flip_prob"] = float(flip_prob)
    if layer:  # the input of this encoder layer is cached, not the descriptors
        fields["layer"] = layer
    h.update(json.dumps(fields, sort_keys=True).encode())
    return h.hexdigest()[:24]


def draw_flips(copies: int, n: int, *, prob: float, seed: int) -> np.ndarray:
    """(K, n) bool: which images of each copy are mirrored. Copy 0 (the clean one) never is."""
    if not 0.0 <= prob <= 1.0:
        raise ValueError(f"data.augment.flip_prob must be in [0, 1]; got {prob}")
    flips = np.random.default_rng([int(seed), 23]).random((copies, n)) < prob
    flips[0] = False
    return flips


def copy_angles(angles: np.ndarray, flips: np.ndarray) -> np.ndarray:
    """angles (n, 3), flips (K, n) -> (K, n, 3): each copy's labels, mirrored where flipped."""
    mirrored = mirror_angles(angles).astype(angles.dtype)
    return np.where(flips[..., None], mirrored[None], angles[None])


def encode_copies(encode: Callable[[jax.Array], jax.Array], images: np.ndarray, *, copies: int,
                  augment: Mapping[str, Any] | None, seed: int, dtype: str,
                  batch_size: int = 32, flips: np.ndarray | None = None) -> np.ndarray:
    """(K, n, h, w, d) maps: copy 0 of the clean images, copies 1.. of augmented draws.

    ``encode``: (B, H, W, 3) -> (B, h, w, d), run at a fixed batch size (one compilation).
    ``flips``: (K, n) bool (``draw_flips``), the images to mirror left-right before encoding.
    """
    if copies < 1:
        raise ValueError(f"copies must be >= 1; got {copies}")
    if copies > 1 and not augment:
        raise ValueError("copies > 1 needs augmentation settings (every copy would be equal)")
    if flips is not None and np.shape(flips) != (copies, len(images)):
        raise ValueError(f"flips must have shape {(copies, len(images))}; got {np.shape(flips)}")
    aug = jax.jit(lambda key, x: augment_images(key, x, **augment)) if augment else None
    out = []
    for k in range(copies):
        chunks = iter(range(0, len(images), batch_size))

        def encode_copy(x, k=k, chunks=chunks):
            start = next(chunks)  # map_batches calls once per chunk, in order
            if k > 0:
                x = aug(jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), k), start), x)
            return encode(x).astype(DTYPES[dtype])

        source = images
        if flips is not None and flips[k].any():
            source = np.where(flips[k][:, None, None, None], images[:, :, ::-1], images)
        out.append(map_batches(encode_copy, source, batch_size))
    return np.stack(out)


def load_or_build(workdir: str | Path, key: str, build: Callable[[], dict[str, np.ndarray]]
                  ) -> tuple[dict[str, np.ndarray], bool]:
    """(arrays, built) for cache ``key`` in ``<workdir>/cache``; built=False when read back."""
    path = wd.cache_dir(workdir) / f"stage2_features_{key}.npz"
    if path.exists():
        try:
            return wd.load_npz(path), False
        except wd.NPZ_ERRORS as err:
            logging.warning("rebuilding %s: unreadable (%s)", path, err)
    arrays = build()
    atomic.save_npz(path, arrays)
    return arrays, True


def make_cached_pose_loss_fn(pose_loss_fn: Callable[..., tuple], bins, *,
                             finetune_from: str = ""
                             ) -> Callable[[nnx.Module, dict, jax.Array], tuple]:
    """``loss_fn(model, batch, key)`` on a batch of cached maps.

    batch: ``query_desc`` (B, h, w, d) (any float dtype), ``angles`` (B, 3) degrees and
    ``template_desc`` (m, N, d). The encoder is not called: it is frozen.

    With ``finetune_from`` (an ``ENCODER_LAYERS`` name) the cache holds that layer's inputs
    instead: batch ``query_inputs`` (B, h', w', c), ``template_inputs`` (m, h', w', c) and
    ``template_keypoints`` (m, N, 2); the encoder runs (and trains) from that layer on, the
    queries and templates in one call, as the fine-tuned stage 2 does.
    """

    def loss_fn(model, batch, key):
        if finetune_from:
            query_desc, template_desc = encode_with_templates(
                lambda x: model.encoder.from_layer(x, finetune_from, train=True),
                batch["query_inputs"].astype(jnp.float32),
                batch["template_inputs"].astype(jnp.float32), batch["template_keypoints"],
                stride=model.encoder.stride)
        else:
            query_desc = batch["query_desc"].astype(jnp.float32)
            template_desc = batch["template_desc"]
        logits = model.pose_logits(query_desc, template_desc,
                                   batch.get("template_mask"), train=True, key=key)
        return pose_loss_fn(logits, batch["angles"], bins)

    return loss_fn


class CachedPoseFeatures:
    """The cached maps of a pose dataset, and its batches for step ``step``.

    Args:
      features: (K, n, h, w, d); angles: (n, 3), or (K, n, 3) when copies differ in their
        labels (mirrored copies, ``copy_angles``).
      batch_size, seed: as the uncached stage (``sampling.indices_for_step``).
      name: the batch key of the maps ("query_inputs" for a partly fine-tuned encoder).
    """

    def __init__(self, features: np.ndarray, angles: np.ndarray, *, batch_size: int, seed: int,
                 name: str = "query_desc"):
        angles = np.asarray(angles)
        if angles.ndim == 2:
            angles = np.broadcast_to(angles, (features.shape[0], *angles.shape))
        if angles.shape[:2] != features.shape[:2] or angles.shape[2:] != (3,):
            raise ValueError(f"features {features.shape[:2]} (copies, images) need angles of "
                             f"shape (images, 3) or (copies, images, 3); got {angles.shape}")
        self.features, self.angles, self.name = features, angles, name
        self.batch_size, self.seed = int(batch_size), int(seed)

    @property
    def copies(self) -> int:
        return self.features.shape[0]

    def batch(self, step: int, rows: Callable[[np.ndarray], np.ndarray] = lambda i: i
              ) -> dict[str, np.ndarray]:
        idx = rows(indices_for_step(self.features.shape[1], step, self.batch_size,
                                    seed=self.seed))
        copy = np.random.default_rng([self.seed, 17, int(step)]).integers(0, self.copies,
                                                                          len(idx))
        return {self.name: self.features[copy, idx], "angles": self.angles[copy, idx]}
