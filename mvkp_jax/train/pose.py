"""Stage 2: the pose network on multi-view correspondence maps (and the baseline's step).

A pose batch holds ``image`` (B, H, W, 3) and ``angles`` (B, 3) degrees, plus the template:
``template_images`` (m, H, W, 3) and ``template_keypoints`` (m, N, 2) when the encoder is
fine-tuned (template descriptors are recomputed from the current encoder every step, in the
same encoder call as the query images), or ``template_desc`` (m, N, d) computed once from the
frozen encoder.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
from flax import nnx

from mvkp_jax import correspondence
from mvkp_jax.geometry import PoseBins
from mvkp_jax.losses.pose import PoseLossFn
from mvkp_jax.train.augment import augment_images, random_mirror


def _augmented(key: jax.Array, batch: Mapping[str, jax.Array],
               augment: Mapping[str, Any] | None, flip_prob: float
               ) -> tuple[jax.Array, jax.Array]:
    """The batch's (images, angles) after the mirror flip and ``augment_images``."""
    images, angles = batch["image"], batch["angles"]
    if flip_prob > 0:  # its own key, so runs without the flip keep their augmentation draws
        k_flip, key = jax.random.split(key)
        images, angles = random_mirror(k_flip, images, angles, prob=flip_prob)
    if augment:
        images = augment_images(key, images, **augment)
    return images, angles


def encode_with_templates(encode: Callable[[jax.Array], jax.Array], queries: jax.Array,
                          templates: jax.Array, template_keypoints: jax.Array, *, stride: int
                          ) -> tuple[jax.Array, jax.Array]:
    """Queries (B, ...) and the m template views (m, ...) through ``encode`` in one call (one
    batch for the trained BatchNorm layers) -> (query maps (B, h, w, d), the templates'
    keypoint descriptors (m, N, d) at ``template_keypoints`` (m, N, 2))."""
    b = queries.shape[0]
    desc = encode(jnp.concatenate([queries, templates]))
    return desc[:b], correspondence.template_keypoint_descriptors(
        desc[b:], template_keypoints, stride=stride)


def make_pose_loss_fn(pose_loss_fn: PoseLossFn, bins: PoseBins, *, finetune_encoder: bool,
                      augment: Mapping[str, Any] | None = None, flip_prob: float = 0.0,
                      finetune_from: str = "") -> Callable[[nnx.Module, dict, jax.Array], tuple]:
    """``loss_fn(model, batch, key)`` for a ``CorrespondencePoseModel``.

    ``pose_loss_fn(logits, angles, bins) -> (loss, aux)`` (e.g. ``losses.get_pose_loss``);
    ``flip_prob``: probability of mirroring an example, label included (``train.augment``).
    ``finetune_from`` (an ``ENCODER_LAYERS`` name, with ``finetune_encoder=False``): train
    the encoder from that layer on, on top of the frozen layers below it; the batch then
    holds the template images and keypoints, as for ``finetune_encoder``.
    """

    def loss_fn(model, batch, key):
        k_aug, k_drop = jax.random.split(key)
        images, angles = _augmented(k_aug, batch, augment, flip_prob)
        if finetune_encoder or finetune_from:
            def encode(x):
                if finetune_encoder:
                    return model.encoder(x, train=True)
                below = jax.lax.stop_gradient(
                    model.encoder.layer_input(x, finetune_from, train=False))
                return model.encoder.from_layer(below, finetune_from, train=True)

            query_desc, template_desc = encode_with_templates(
                encode, images, batch["template_images"], batch["template_keypoints"],
                stride=model.encoder.stride)
        else:
            query_desc = jax.lax.stop_gradient(model.encoder(images, train=False))
            template_desc = batch["template_desc"]
        logits = model.pose_logits(query_desc, template_desc, batch.get("template_mask"),
                                   train=True, key=k_drop)
        return pose_loss_fn(logits, angles, bins)

    return loss_fn


def make_baseline_loss_fn(pose_loss_fn: PoseLossFn, bins: PoseBins, *,
                          augment: Mapping[str, Any] | None = None, flip_prob: float = 0.0
                          ) -> Callable[[nnx.Module, dict, jax.Array], tuple]:
    """``loss_fn(model, batch, key)`` for a ``ViewpointBaseline`` (encoder trained too)."""

    def loss_fn(model, batch, key):
        k_aug, k_drop = jax.random.split(key)
        images, angles = _augmented(k_aug, batch, augment, flip_prob)
        return pose_loss_fn(model(images, train=True, key=k_drop), angles, bins)

    return loss_fn
