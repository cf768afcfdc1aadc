"""Image augmentation as the authors did it, inside the jitted step.

Colour scaling: with probability ``color_prob`` each RGB channel is multiplied by a factor
drawn from U(color_range). Down-up resizing: with probability ``resize_prob`` the image is
resized down to one of ``resize_fractions`` of its size and back (the authors: 224 -> 56 or
112 -> 224), which imitates low-resolution real crops. Geometry is unchanged, so keypoints
need no update.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp


def color_scale(key: jax.Array, images: jax.Array, *, prob: float,
                value_range: Sequence[float]) -> jax.Array:
    """images (B, H, W, 3) in [0, 1] -> same, channels scaled with probability ``prob``."""
    k_apply, k_scale = jax.random.split(key)
    b = images.shape[0]
    apply = jax.random.bernoulli(k_apply, prob, (b, 1, 1, 1))
    scale = jax.random.uniform(k_scale, (b, 1, 1, 3), minval=value_range[0],
                               maxval=value_range[1])
    return jnp.clip(jnp.where(apply, images * scale, images), 0.0, 1.0)


def down_up_resize(key: jax.Array, images: jax.Array, *, prob: float,
                   fractions: Sequence[float]) -> jax.Array:
    """images (B, H, W, C) -> same shape, each resized down and up with probability ``prob``."""
    b, h, w, c = images.shape
    k_apply, k_choice = jax.random.split(key)
    apply = jax.random.bernoulli(k_apply, prob, (b,))
    choice = jax.random.randint(k_choice, (b,), 0, len(fractions))
    out = images
    for i, frac in enumerate(fractions):
        small = (max(1, round(h * frac)), max(1, round(w * frac)))
        blurred = jax.image.resize(jax.image.resize(images, (b, *small, c), "linear"),
                                   images.shape, "linear")
        pick = (apply & (choice == i))[:, None, None, None]
        out = jnp.where(pick, blurred, out)
    return out


def augment_images(key: jax.Array, images: jax.Array, *, color_prob: float,
                   color_range: Sequence[float], resize_prob: float,
                   resize_fractions: Sequence[float]) -> jax.Array:
    """Both augmentations with independent keys: (B, H, W, 3) -> (B, H, W, 3)."""
    k1, k2 = jax.random.split(key)
    images = color_scale(k1, images, prob=color_prob, value_range=color_range)
    return down_up_resize(k2, images, prob=resize_prob, fractions=resize_fractions)
