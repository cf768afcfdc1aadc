"""Angles <-> classification bins inside ``jit``, and decoding of the pose heads' logits.

``geometry.AngleBins`` is the host-side (NumPy, float64) source of truth for the binning; the
jnp functions here reproduce its ``encode`` / ``decode`` for traced float32 arrays.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from mvkp_jax.geometry import AngleBins, PoseBins

DECODE_METHODS = ("argmax", "soft")  # ``decode_angles``' methods (config ``pose.decode``)

HEADS = ("azimuth", "elevation", "tilt")


def encode_angle(angle: ArrayLike, bins: AngleBins) -> jax.Array:
    """jnp twin of ``AngleBins.encode``: degrees (any shape) -> int32 bin indices.

    The floor is corrected against the bin edges ``low + k * width`` computed in float32, so
    the result equals ``AngleBins.encode`` exactly whenever those edges are representable in
    float32 (every binning with integer edges, e.g. all of ``make_pose_bins``'s defaults).
    """
    a = jnp.asarray(angle, jnp.float32)
    width = jnp.float32(bins.width)
    low = jnp.float32(bins.low)
    if not bins.circular:
        # geometry.wrap_degrees into (-180, 180]; subtracting whole turns is exact in float32
        # for |a| <= 1440 (Sterbenz), unlike mod(a + 180, 360), which rounds a + 180.
        a = a - 360.0 * jnp.ceil((a - 180.0) / 360.0)
        # wrap_degrees computes a + 180 in float64, which rounds |a| <= 2^-46 to exactly 0.
        a = jnp.where(jnp.abs(a) <= 2.0**-46, 0.0, a)
    idx = jnp.floor((a - low) / width)
    # float32 division can round across an edge; compare with the edges themselves instead.
    idx = idx - (a < low + idx * width) + (a >= low + (idx + 1.0) * width)
    idx = idx.astype(jnp.int32)
    if bins.circular:
        return jnp.mod(idx, bins.num_bins)
    return jnp.clip(idx, 0, bins.num_bins - 1)


def encode_angles(angles: ArrayLike, bins: PoseBins) -> jax.Array:
    """(B, 3) degrees (azimuth, elevation, tilt) -> (B, 3) int32 bin indices."""
    angles = jnp.asarray(angles)
    if angles.ndim != 2 or angles.shape[-1] != 3:
        raise ValueError(f"angles must have shape (B, 3); got {angles.shape}")
    return jnp.stack([encode_angle(angles[:, i], b) for i, b in enumerate(bins)], axis=-1)


def bin_centres(bins: AngleBins) -> jax.Array:
    """(num_bins,) float32 degrees at the bin centres, as ``AngleBins.decode``."""
    centres = bins.low + (jnp.arange(bins.num_bins, dtype=jnp.float32) + 0.5) * bins.width
    return jnp.mod(centres, 360.0) if bins.circular else centres


def _soft_angle(probs: jax.Array, bins: AngleBins, window: int) -> jax.Array:
    """Probability-weighted angle over bins argmax +- window: (B, n) -> (B,) degrees."""
    n = bins.num_bins
    centre = jnp.argmax(probs, axis=-1)
    offsets = jnp.arange(-window, window + 1)
    idx = centre[:, None] + offsets[None, :]
    if bins.circular:
        keep = jnp.ones(idx.shape, bool)
        idx = jnp.mod(idx, n)
    else:
        keep = (idx >= 0) & (idx < n)
        idx = jnp.clip(idx, 0, n - 1)
    w = jnp.where(keep, jnp.take_along_axis(probs, idx, axis=-1), 0.0)
    angle = bin_centres(bins)[idx]
    if bins.circular:
        rad = jnp.deg2rad(angle)
        mean = jnp.arctan2((w * jnp.sin(rad)).sum(-1), (w * jnp.cos(rad)).sum(-1))
        return jnp.mod(jnp.rad2deg(mean), 360.0)
    return (w * angle).sum(-1) / w.sum(-1)


def decode_angles(
    logits: Mapping[str, jax.Array],
    bins: PoseBins,
    *,
    method: Literal["argmax", "soft"] = "argmax",
    window: int = 2,
) -> tuple[jax.Array, jax.Array]:
    """Pose heads' logits -> angles and a confidence.

    Args:
      logits: {"azimuth": (B, n_az), "elevation": (B, n_el), "tilt": (B, n_tilt)}.
      bins: the binning the heads were trained with.
      method: "argmax" returns the centre of the most probable bin (the authors' decoding);
        "soft" the probability-weighted mean of the bin centres within ``window`` bins of the
        argmax (circular mean for circular bins, linear mean for linear bins, whose window is
        cut at the ends).
      window: half width of the soft window, in bins.
    Returns:
      angles (B, 3) float32 degrees (azimuth, elevation, tilt) and confidence (B,): the
      product of the three heads' maximum softmax probabilities, i.e. the probability of the
      predicted bin triple if the heads are independent. Its scale depends on the bin
      counts; ``PoseEstimator`` reports ``pose_score``, calibrated, instead.
    """
    if method not in DECODE_METHODS:
        raise ValueError(f"method must be one of {DECODE_METHODS}; got {method!r}")
    angles, confidence = [], 1.0
    for name, b in zip(HEADS, bins):
        if name not in logits:
            raise ValueError(f"logits is missing head {name!r}; expected keys {HEADS}")
        head = jnp.asarray(logits[name])
        if head.ndim != 2 or head.shape[-1] != b.num_bins:
            raise ValueError(f"logits[{name!r}] must be (B, {b.num_bins}); got {head.shape}")
        probs = jax.nn.softmax(head, axis=-1)
        confidence = confidence * probs.max(-1)
        if method == "argmax":
            angles.append(bin_centres(b)[jnp.argmax(probs, axis=-1)])
        else:
            angles.append(_soft_angle(probs, b, window))
    return jnp.stack(angles, axis=-1), confidence


def window_mass(probs: jax.Array, bins: AngleBins, angle: jax.Array,
                half_width: float) -> jax.Array:
    """Probability mass of the bins whose centres lie within ``half_width`` degrees of
    ``angle``: probs (B, n), angle (B,) degrees -> (B,) in [0, 1].

    Circular bins measure the distance around the circle, linear bins along the line.
    """
    centres = bin_centres(bins)[None, :]
    diff = jnp.abs(centres - jnp.asarray(angle, jnp.float32)[:, None])
    if bins.circular:
        diff = jnp.minimum(diff, 360.0 - diff)
    return jnp.where(diff <= half_width, probs, 0.0).sum(-1)


def pose_score(logits: Mapping[str, jax.Array], bins: PoseBins, angles: jax.Array, *,
               half_width: float = 30.0) -> jax.Array:
    """Raw (uncalibrated) confidence of decoded ``angles`` (B, 3): (B,) in [0, 1].

    The product over the three heads of the softmax mass within ``half_width`` degrees of
    that head's decoded angle: if the heads were independent and their distributions true,
    the probability that every angle is within ``half_width`` of the truth. Unlike the
    top-bin probability it does not depend on the bin width. ``mvkp_jax.calibration`` maps
    it to P(geodesic error < pi/6).
    """
    score = 1.0
    for i, (name, b) in enumerate(zip(HEADS, bins)):
        probs = jax.nn.softmax(jnp.asarray(logits[name]), axis=-1)
        score = score * window_mass(probs, b, angles[:, i], half_width)
    return score
