"""Random smooth warps of stage-1 query images, with their supervised points moved along.

Stage 1 matches one template model against a few thousand training shapes, and a real chair
differs from all of them in its proportions. A warp changes an image's proportions
(anisotropic scale and shear about the centre) and bends it smoothly (a sum of low-frequency
sinusoids), and moves every supervised point to where its pixel went. The descriptor must then
name a point by what it looks like, not by where it sits in the training silhouettes. The
template renders stay clean. Not in the authors' recipe (``descriptor.warp`` in the configs).

Coordinates are pixels (x, y), pixel centres at +0.5, as the losses use. The warp is defined
backward: output position q shows input position

    T(q) = c + A (q - c) + d(q),  c the image centre,  A = diag(e^sx, e^sy) [[1, k], [0, 1]],
    d(q) = sum_j a_j sin(2 pi <w_j, q> / side + phi_j),  |w_j| = 1,  sum_j |a_j| <= elastic side.

An input point p moves to the q with T(q) = p, found by the fixed-point iteration
q <- c + A^-1 (p - c - d(q)). It contracts with factor at most ``contraction(...)`` < 1, the
bound that ``check_warp`` enforces.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.scipy import ndimage

from mvkp_jax.config_constants import WARP_DEFAULTS  # noqa: F401 - re-exported

NUM_WAVES = 3       # sinusoids in d: enough to bend two parts differently, few enough to stay smooth
FIXED_POINT_ITERATIONS = 24
MAX_CONTRACTION = 0.75  # 0.75 ** 24 < 1e-3: the inverse is exact to well under a pixel


def contraction(scale: float, shear: float, elastic: float) -> float:
    """An upper bound on the Lipschitz constant of q -> A^-1 d(q) over every draw."""
    return math.exp(scale) * (1.0 + shear) * 2.0 * math.pi * elastic


def check_warp(prob: float, scale: float, shear: float, elastic: float) -> None:
    """Raise ``ValueError`` naming the field when the warp settings are out of range."""
    if not 0.0 <= prob <= 1.0:
        raise ValueError(f"descriptor.warp.prob must be in [0, 1]; got {prob}")
    for name, value in (("scale", scale), ("shear", shear), ("elastic", elastic)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"descriptor.warp.{name} must be finite and >= 0; got {value}")
    bound = contraction(scale, shear, elastic)
    if bound >= MAX_CONTRACTION:
        raise ValueError(
            f"descriptor.warp is too strong to invert: exp(scale) (1 + shear) 2 pi elastic = "
            f"{bound:.3f} must be < {MAX_CONTRACTION} (lower elastic, scale or shear)")


def draw_warps(key: jax.Array, batch: int, *, prob: float, scale: float, shear: float,
               elastic: float) -> dict[str, jax.Array]:
    """Per-image warp parameters; an image not drawn (probability 1 - prob) gets the identity.

    Returns ``matrix`` (B, 2, 2) A, ``amplitude`` (B, J, 2) a_j in units of the image side,
    ``direction`` (B, J, 2) unit w_j, ``phase`` (B, J) phi_j, and ``apply`` (B,) bool.
    """
    check_warp(prob, scale, shear, elastic)
    k_apply, k_scale, k_shear, k_amp, k_len, k_dir, k_phase = jax.random.split(key, 7)
    apply = jax.random.bernoulli(k_apply, prob, (batch,))
    log_scale = jax.random.uniform(k_scale, (batch, 2), minval=-scale, maxval=scale)
    k = jax.random.uniform(k_shear, (batch,), minval=-shear, maxval=shear)
    zeros = jnp.zeros_like(k)
    sx, sy = jnp.exp(log_scale[:, 0]), jnp.exp(log_scale[:, 1])
    matrix = jnp.stack([jnp.stack([sx, sx * k], -1), jnp.stack([zeros, sy], -1)], -2)
    # Amplitudes: a random direction each, lengths summing to at most `elastic`.
    angle = jax.random.uniform(k_amp, (batch, NUM_WAVES), maxval=2 * jnp.pi)
    length = jax.random.uniform(k_len, (batch, NUM_WAVES), maxval=elastic / NUM_WAVES)
    amplitude = length[..., None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    theta = jax.random.uniform(k_dir, (batch, NUM_WAVES), maxval=2 * jnp.pi)
    direction = jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    phase = jax.random.uniform(k_phase, (batch, NUM_WAVES), maxval=2 * jnp.pi)
    identity = jnp.broadcast_to(jnp.eye(2), matrix.shape)
    return {"matrix": jnp.where(apply[:, None, None], matrix, identity),
            "amplitude": jnp.where(apply[:, None, None], amplitude, 0.0),
            "direction": direction, "phase": phase, "apply": apply}


def _displacement(warp: dict[str, jax.Array], q: jax.Array, side: float) -> jax.Array:
    """d(q) in pixels for one image's parameters: q (..., 2) -> (..., 2)."""
    arg = 2 * jnp.pi * (q @ warp["direction"].T) / side + warp["phase"]     # (..., J)
    return side * jnp.sin(arg) @ warp["amplitude"]


def source_positions(warp: dict[str, jax.Array], q: jax.Array, centre: jax.Array,
                     side: float) -> jax.Array:
    """T(q): the input position that output position q shows; q (..., 2) pixels -> (..., 2)."""
    return centre + (q - centre) @ warp["matrix"].T + _displacement(warp, q, side)


def moved_points(warp: dict[str, jax.Array], p: jax.Array, centre: jax.Array,
                 side: float) -> jax.Array:
    """The output position q with T(q) = p, for input points p (P, 2) -> (P, 2)."""
    inverse = jnp.linalg.inv(warp["matrix"])

    def step(q, _):
        return centre + (p - centre - _displacement(warp, q, side)) @ inverse.T, None

    q, _ = jax.lax.scan(step, centre + (p - centre) @ inverse.T, None,
                        length=FIXED_POINT_ITERATIONS)
    return q


def _warp_one(warp, image, points, valid):
    h, w, _ = image.shape
    centre = jnp.array([w / 2, h / 2], jnp.float32)
    side = float(max(h, w))
    xs, ys = jnp.meshgrid(jnp.arange(w) + 0.5, jnp.arange(h) + 0.5)
    src = source_positions(warp, jnp.stack([xs, ys], -1), centre, side)      # (H, W, 2)
    # map_coordinates indexes arrays (row, col), pixel centres at integers.
    coords = [src[..., 1] - 0.5, src[..., 0] - 0.5]
    warped = jax.vmap(lambda ch: ndimage.map_coordinates(ch, coords, order=1, mode="nearest"),
                      in_axes=-1, out_axes=-1)(image)
    # Padding rows may hold anything: move a finite stand-in and keep their values.
    moved = moved_points(warp, jnp.where(valid[:, None], points, centre), centre, side)
    moved = jnp.where(valid[:, None], moved, points)
    inside = jnp.all((moved >= 0) & (moved <= jnp.array([w, h], moved.dtype)), axis=-1)
    return warped, moved, valid & inside


def random_warp(key: jax.Array, images: jax.Array, points: jax.Array, valid: jax.Array, *,
                prob: float, scale: float, shear: float, elastic: float
                ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Warp each image with probability ``prob`` and move its points with it.

    Args:
      images: (B, H, W, C); points: (B, P, 2) pixel (x, y); valid: (B, P) bool.
      scale: log-scale half-range per axis; shear: shear half-range; elastic: the sinusoids'
        total amplitude as a fraction of the image side.
    Returns:
      images, points, valid with the same shapes: unwarped images and their points unchanged;
      a point warped out of the image is no longer valid.
    """
    if images.ndim != 4 or points.shape != (images.shape[0], points.shape[1], 2):
        raise ValueError(f"random_warp needs images (B, H, W, C) and points (B, P, 2); got "
                         f"{images.shape} and {points.shape}")
    warps = draw_warps(key, images.shape[0], prob=prob, scale=scale, shear=shear,
                       elastic=elastic)
    apply = warps.pop("apply")
    warped, moved, moved_valid = jax.vmap(_warp_one)(warps, images, points, valid)
    return (jnp.where(apply[:, None, None, None], warped, images),
            jnp.where(apply[:, None, None], moved, points),
            jnp.where(apply[:, None], moved_valid, valid))
