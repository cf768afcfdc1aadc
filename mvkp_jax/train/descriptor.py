"""Stage 1: the descriptor network, trained Siamese-style on (image, template render) pairs.

A pair batch holds ``image1`` (B, H, W, 3) (real or real-like images), ``image2`` (B, H, W, 3)
(random renders of the class template), ``points1`` / ``points2`` (B, P, 2) dense skeleton
points in schema order (so row p of both is the same physical point) and ``valid`` (B, P), the
point is visible in both images. Both images go through ONE encoder call (shared weights, one
set of batch statistics).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mvkp_jax import geometry
from mvkp_jax.losses import CorrespondenceLossFn
from mvkp_jax.train.augment import augment_images
from mvkp_jax.train.warp import random_warp


def pick_templates(image_azimuth: np.ndarray, pool_azimuth: np.ndarray, max_gap: float,
                   rng: np.random.Generator) -> np.ndarray:
    """A template render for each image, drawn uniformly among those within ``max_gap``.

    The gap is the circular azimuth difference in degrees; ``max_gap >= 180`` is the paper's
    uniform draw over the whole pool. An image with no render that near gets the nearest one.

    Args:
      image_azimuth: (B,) degrees; pool_azimuth: (T,) degrees of the template renders.
    Returns:
      (B,) int indices into the pool.
    """
    if not max_gap > 0:
        raise ValueError(f"descriptor.pair_max_azimuth_gap must be > 0 degrees; got {max_gap}")
    n = len(pool_azimuth)
    if max_gap >= 180.0:
        return rng.integers(0, n, len(image_azimuth))
    diff = geometry.azimuth_gap(np.asarray(image_azimuth)[:, None],
                                np.asarray(pool_azimuth)[None, :])             # (B, T)
    allowed = diff <= max_gap
    none = np.flatnonzero(~allowed.any(1))
    allowed[none, np.argmin(diff[none], axis=1)] = True
    # Uniform among the allowed renders: the argmax of uniform keys over the allowed set.
    keys = np.where(allowed, rng.random(diff.shape), -1.0)
    return np.argmax(keys, axis=1)


def make_descriptor_loss_fn(contrastive_fn: CorrespondenceLossFn, *, stride: int,
                            augment: Mapping[str, Any] | None = None,
                            warp: Mapping[str, Any] | None = None
                            ) -> Callable[[nnx.Module, dict, jax.Array], tuple]:
    """``loss_fn(encoder, pair_batch, key)`` for ``train.state.make_train_step``.

    ``contrastive_fn`` has the signature of ``mvkp_jax.losses.contrastive`` (hyper-parameters
    bound, e.g. by ``losses.get_loss``). ``augment`` (kwargs of ``augment_images``) and
    ``warp`` (kwargs of ``train.warp.random_warp``, which also moves ``points1``; None or
    ``prob`` 0: off) are applied to ``image1`` only: the template renders are clean by
    construction.
    """
    warp = dict(warp) if warp and warp["prob"] > 0 else None

    def loss_fn(encoder, batch, key):
        k_aug, k_loss = jax.random.split(key)
        image1, points1, valid = batch["image1"], batch["points1"], batch["valid"]
        if warp:  # split only here, so that runs without the warp keep their draws
            k_aug, k_warp = jax.random.split(k_aug)
            image1, points1, valid = random_warp(k_warp, image1, points1, valid, **warp)
        if augment:
            image1 = augment_images(k_aug, image1, **augment)
        b = image1.shape[0]
        desc = encoder(jnp.concatenate([image1, batch["image2"]], axis=0), train=True)
        return contrastive_fn(desc[:b], desc[b:], points1, batch["points2"], valid, k_loss,
                              stride=stride)

    return loss_fn
