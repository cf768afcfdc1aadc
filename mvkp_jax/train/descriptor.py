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
from mvkp_jax.losses.contrastive import sample_points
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


def edge_classification_loss(logits: jax.Array, valid: jax.Array, points_per_edge: int
                             ) -> tuple[jax.Array, jax.Array]:
    """Cross-entropy of each skeleton point's descriptor against the edge it lies on.

    Point ``points_per_edge * e + j`` lies on edge e (``keypoints.densify``); the two end
    points of each edge are left out, since they are shared with the edges that meet there.

    Args:
      logits: (B, P, E) ``edge_head`` outputs at the P = E * points_per_edge points.
      valid: (B, P) bool, the point is visible.
    Returns:
      (mean cross-entropy, accuracy) over the valid interior points (0, 0 when none).
    """
    b, p, e = logits.shape
    if p != e * points_per_edge:
        raise ValueError(f"edge classification needs the {e} x {points_per_edge} skeleton "
                         f"points in densify order; got {p} points")
    j = jnp.arange(p) % points_per_edge
    labels = jnp.arange(p) // points_per_edge
    mask = valid & ((j > 0) & (j < points_per_edge - 1))[None]
    logp = jax.nn.log_softmax(logits, axis=-1)
    nll = -jnp.take_along_axis(logp, jnp.broadcast_to(labels, (b, p))[..., None], -1)[..., 0]
    count = jnp.maximum(mask.sum(), 1)
    hits = (jnp.argmax(logits, -1) == labels[None]) & mask
    return jnp.where(mask, nll, 0.0).sum() / count, hits.sum() / count


def make_descriptor_loss_fn(contrastive_fn: CorrespondenceLossFn, *, stride: int,
                            augment: Mapping[str, Any] | None = None,
                            warp: Mapping[str, Any] | None = None,
                            edge_weight: float = 0.0, points_per_edge: int = 10
                            ) -> Callable[[nnx.Module, dict, jax.Array], tuple]:
    """``loss_fn(encoder, pair_batch, key)`` for ``train.state.make_train_step``.

    ``contrastive_fn`` has the signature of ``mvkp_jax.losses.contrastive`` (hyper-parameters
    bound, e.g. by ``losses.get_loss``). ``augment`` (kwargs of ``augment_images``) and
    ``warp`` (kwargs of ``train.warp.random_warp``, which also moves ``points1``; None or
    ``prob`` 0: off) are applied to ``image1`` only: the template renders are clean by
    construction. ``edge_weight`` > 0 adds that multiple of ``edge_classification_loss`` on
    both images' points (the encoder needs its ``edge_head``), so that a descriptor names the
    part of the skeleton it lies on, the left and right copies apart.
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
        loss, aux = contrastive_fn(desc[:b], desc[b:], points1, batch["points2"], valid,
                                   k_loss, stride=stride)
        if edge_weight > 0:
            points = jnp.concatenate([points1, batch["points2"]], axis=0)
            logits = encoder.edge_head(sample_points(desc, points, stride))
            ce, acc = edge_classification_loss(logits, jnp.concatenate([valid, valid]),
                                               points_per_edge)
            loss = loss + edge_weight * ce
            aux = {**aux, "edge_ce": ce, "edge_acc": acc}
        return loss, aux

    return loss_fn
