"""Image augmentation as the authors did it, inside the jitted step.

Colour scaling: with probability ``color_prob`` each RGB channel is multiplied by a factor
drawn from U(color_range). Down-up resizing: with probability ``resize_prob`` the image is
resized down to one of ``resize_fractions`` of its size and back (the authors: 224 -> 56 or
112 -> 224), which imitates low-resolution real crops. Geometry is unchanged, so keypoints
need no update.

Mirror flip (stage 2 and the baseline only, ``data.augment.flip_prob``): with probability
``flip_prob`` an image is mirrored left-right and its pose label becomes
``geometry.mirror_angles`` of it, (-azimuth, elevation, -tilt), the pose at which a left-right
symmetric object shows that mirror image. Stage 1 is not flipped: its point pairs would need
the left-right permutation of every supervised point, which the surface correspondences lack.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

from mvkp_jax.geometry import MIRROR_SIGNS, wrap_azimuth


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


def mirror_pose_labels(angles: jax.Array) -> jax.Array:
    """(B, 3) degrees -> the mirrored image's pose (``geometry.mirror_angles``, in jnp)."""
    out = angles * jnp.asarray(MIRROR_SIGNS, angles.dtype)
    return out.at[:, 0].set(wrap_azimuth(out[:, 0], jnp))


def random_mirror(key: jax.Array, images: jax.Array, angles: jax.Array, *, prob: float
                  ) -> tuple[jax.Array, jax.Array]:
    """Each (image (H, W, C), angles (3,)) of a batch mirrored left-right with probability
    ``prob``: pixel column u -> W - 1 - u and the label by ``mirror_pose_labels``.

    images (B, H, W, C), angles (B, 3) degrees -> both, same shapes.
    """
    flip = jax.random.bernoulli(key, prob, (images.shape[0],))
    images = jnp.where(flip[:, None, None, None], images[:, :, ::-1], images)
    return images, jnp.where(flip[:, None], mirror_pose_labels(angles), angles)
