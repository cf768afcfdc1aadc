"""Test-time flip: average the pose heads over the image and its left-right mirror.

The mirror of an image of a left-right symmetric object shows it at
``geometry.mirror_angles`` of the pose, (-azimuth, elevation, -tilt). So a model's logits on
the flipped image, with the azimuth and tilt bins mirrored, are a second estimate of the same
pose's distribution. ``with_test_time_flip`` combines the two as the normalised geometric mean
of the two softmax distributions (the mean of the log-probabilities), which keeps the scale
of one distribution, so ``decoding.pose_score`` and its calibration read it the same way.

The combined prediction is mirror-equivariant by construction: the flipped image gets exactly
the mirrored angles. Measured on 2,000 held-out procedural chairs, it raised Acc_pi/6 by 0.018
to 0.041 for each of five trained models of the method (every paired interval above 0), at
twice the inference cost (docs/experiments/2026-12-21-test-time-flip.md). Every category of
docs/method.md is left-right symmetric; for one that is not, turn it off
(``config.pose.test_time_flip = False``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from mvkp_jax.decoding import HEADS
from mvkp_jax.geometry import MIRROR_SIGNS, AngleBins, PoseBins

LogitsFn = Callable[[jax.Array], Mapping[str, jax.Array]]


def mirror_permutation(bins: AngleBins, sign: float) -> np.ndarray:
    """(num_bins,) int: index of the bin that holds each bin's mirrored centre.

    ``sign`` -1 mirrors the angle (angle -> -angle), +1 keeps it (the identity). Raises
    ``ValueError`` where the binning is not symmetric about 0 (a linear range such as
    [-20, 30)), since its mirrored bins would not be bins.
    """
    n = bins.num_bins
    if sign == 1.0:
        return np.arange(n)
    centres = bins.low + (np.arange(n) + 0.5) * bins.width
    index = bins.encode(-centres)
    gap = bins.low + (index + 0.5) * bins.width + centres
    if bins.circular:
        gap = (gap + 180.0) % 360.0 - 180.0
    if not np.allclose(gap, 0.0, atol=1e-6 * max(1.0, bins.width)):
        raise ValueError(f"the binning [{bins.low}, {bins.high}) in {n} bins is not symmetric "
                         "about 0: test-time flip needs mirror-symmetric bins")
    return index


def mirror_logits_permutations(bins: PoseBins) -> dict[str, np.ndarray]:
    """Each head's ``mirror_permutation`` (raises ``ValueError`` for a non-symmetric one)."""
    return {name: mirror_permutation(b, sign) for name, b, sign in zip(HEADS, bins, MIRROR_SIGNS)}


def mirror_logits(logits: Mapping[str, jax.Array], bins: PoseBins) -> dict[str, jax.Array]:
    """Heads' logits (B, n_head) of an image -> those of the mirrored pose (bins permuted)."""
    return {name: jnp.asarray(logits[name])[:, perm]
            for name, perm in mirror_logits_permutations(bins).items()}


def flip_averaged_logits(logits: Mapping[str, jax.Array],
                         flipped_logits: Mapping[str, jax.Array],
                         bins: PoseBins) -> dict[str, jax.Array]:
    """Mean of the log-probabilities of ``logits`` and of the mirrored ``flipped_logits``
    (the logits of the left-right flipped image): (B, n_head) per head."""
    mirrored = mirror_logits(flipped_logits, bins)
    return {name: 0.5 * (jax.nn.log_softmax(logits[name], axis=-1)
                         + jax.nn.log_softmax(mirrored[name], axis=-1)) for name in HEADS}


def with_test_time_flip(logits_fn: LogitsFn, bins: PoseBins) -> LogitsFn:
    """``logits_fn`` (images (B, H, W, 3) -> heads' logits) run on the images and their
    mirrors in one batch of 2B, combined by ``flip_averaged_logits``. The model must be in
    eval mode (batch statistics would mix the two halves)."""

    def flipped(images: jax.Array) -> dict[str, jax.Array]:
        b = images.shape[0]
        both = logits_fn(jnp.concatenate([images, images[:, :, ::-1]], axis=0))
        return flip_averaged_logits({k: v[:b] for k, v in both.items()},
                                    {k: v[b:] for k, v in both.items()}, bins)

    return flipped
