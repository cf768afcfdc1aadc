"""Convolutional spatial transformer (UCN, Choy et al. 2016) as a drop-in k x k conv block.

At every pixel a small 1x1-conv network predicts a 2x2 affine ``theta``; the k x k patch
around the pixel is resampled bilinearly at the transformed offsets, the patches are laid
out as a (H*k, W*k) grid and a stride-k 'VALID' conv (the same HWIO kernel as the plain
k x k conv) is applied. With ``theta = I`` this equals the plain 'SAME' k x k convolution,
so the block starts as that conv and can load its (e.g. ImageNet) weights.

Offset convention: kernel tap (u, v) (row, column) has offset (dx, dy) = (v - r, u - r),
r = (k - 1) // 2 (Flax 'SAME'), and samples the input at
(column, row) = (j + a11 dx + a12 dy, i + a21 dx + a22 dy) for theta = [[a11, a12], [a21, a22]].
Samples outside the map read zero, like the plain conv's zero padding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from mvkp_jax.models import layers
from mvkp_jax.models.layers import BN_EPSILON, BN_MOMENTUM

IDENTITY_THETA = (1.0, 0.0, 0.0, 1.0)  # (a11, a12, a21, a22)


def patch_offsets(kernel: int) -> jax.Array:
    """Offsets (dx, dy) of the k x k taps in row-major tap order.

    Returns:
      (k * k, 2) float32; row u * k + v is (v - r, u - r).
    """
    r = (kernel - 1) // 2
    d = jnp.arange(kernel, dtype=jnp.float32) - r
    dy, dx = jnp.meshgrid(d, d, indexing="ij")
    return jnp.stack([dx.ravel(), dy.ravel()], axis=-1)


def bilinear_sample(x: jax.Array, cols: jax.Array, rows: jax.Array) -> jax.Array:
    """Bilinear samples of a feature map at fractional pixel-index positions, zero outside.

    Args:
      x: (B, H, W, C).
      cols, rows: (B, N) positions in pixel-index units (integer = a pixel's centre).
    Returns:
      (B, N, C).
    """
    b, h, w, c = x.shape
    flat = x.reshape(b * h * w, c)
    base = (jnp.arange(b, dtype=jnp.int32) * (h * w))[:, None]
    c0, r0 = jnp.floor(cols), jnp.floor(rows)
    fc, fr = cols - c0, rows - r0
    # Corners (r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1) on a trailing axis.
    rr = r0.astype(jnp.int32)[..., None] + jnp.array([0, 0, 1, 1], jnp.int32)
    cc = c0.astype(jnp.int32)[..., None] + jnp.array([0, 1, 0, 1], jnp.int32)
    weights = jnp.stack([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc], -1)
    weights = weights * ((rr >= 0) & (rr < h) & (cc >= 0) & (cc < w))
    # One flat row gather over the whole batch: its gradient (a scatter-add) is several
    # times faster on CPU than that of four per-example (vmapped) gathers.
    idx = base[..., None] + jnp.clip(rr, 0, h - 1) * w + jnp.clip(cc, 0, w - 1)
    return jnp.einsum("bnk,bnkc->bnc", weights, flat[idx])


def transformed_patch_grid(x: jax.Array, theta: jax.Array, kernel: int) -> jax.Array:
    """Resample every pixel's k x k patch through its affine and tile the patches.

    Args:
      x: (B, H, W, C) features.
      theta: (B, H, W, 2, 2) per-pixel affine acting on (dx, dy) offsets.
      kernel: patch size k.
    Returns:
      (B, H * k, W * k, C); block (i, j) holds pixel (i, j)'s transformed patch, tap (u, v)
      at row i * k + u, column j * k + v.
    """
    b, h, w, c = x.shape
    patches = transformed_patches(x, theta, kernel).transpose(0, 1, 3, 2, 4, 5)
    return patches.reshape(b, h * kernel, w * kernel, c)


def transformed_patches(x: jax.Array, theta: jax.Array, kernel: int) -> jax.Array:
    """``transformed_patch_grid`` before tiling: (B, H, W, k, k, C), tap (u, v) of pixel
    (i, j) at [:, i, j, u, v]."""
    b, h, w, c = x.shape
    if theta.shape != (b, h, w, 2, 2):
        raise ValueError(f"theta must have shape {(b, h, w, 2, 2)}, got {theta.shape}")
    offsets = jnp.einsum("bhwij,kj->bhwki", theta, patch_offsets(kernel))  # (B, H, W, k*k, 2)
    rows_i, cols_j = jnp.meshgrid(jnp.arange(h, dtype=x.dtype), jnp.arange(w, dtype=x.dtype),
                                  indexing="ij")
    cols = cols_j[None, :, :, None] + offsets[..., 0]
    rows = rows_i[None, :, :, None] + offsets[..., 1]
    samples = bilinear_sample(x, cols.reshape(b, -1), rows.reshape(b, -1))
    return samples.reshape(b, h, w, kernel, kernel, c)


class AffinePredictor(nnx.Module):
    """Per-pixel 2x2 affine from features: 1x1 conv -> ReLU -> 1x1 conv, initialised to I.

    The last conv has zero kernel and bias ``IDENTITY_THETA``, so the output starts at the
    identity everywhere while its gradient is non-zero.
    """

    def __init__(self, in_ch: int, hidden: int = 32, *, num_convs: int = 2,
                 rngs: nnx.Rngs) -> None:
        if num_convs < 2:
            raise ValueError(f"the affine predictor needs >= 2 convs; got {num_convs}")
        self.hidden = nnx.Conv(in_ch, hidden, (1, 1), rngs=rngs)
        # The authors' predictor has 3 convs (num_convs=3); the extra ones sit in between.
        self.extra = nnx.List([nnx.Conv(hidden, hidden, (1, 1), rngs=rngs)
                               for _ in range(num_convs - 2)])
        self.out = nnx.Conv(hidden, 4, (1, 1), kernel_init=nnx.initializers.zeros,
                            bias_init=lambda *_: jnp.asarray(IDENTITY_THETA, jnp.float32),
                            rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        """x: (B, H, W, C) -> theta (B, H, W, 2, 2)."""
        h = jax.nn.relu(self.hidden(x))
        for conv in self.extra:
            h = jax.nn.relu(conv(h))
        t = self.out(h)
        return t.reshape(t.shape[:-1] + (2, 2))


class ConvSTNBN(nnx.Module):
    """Conv spatial transformer + k x k conv (no bias) + BatchNorm + ReLU.

    Same parameter names and shapes as ``layers.ConvBN`` (``conv``, ``bn``) plus ``loc``, so
    a plain conv-BN block's weights load into it unchanged.

    Args:
      in_ch: input channels.
      out_ch: output channels.
      kernel: patch / kernel size k.
      loc_hidden: hidden width of the affine predictor.
      loc_convs: 1x1 convs of the affine predictor (2 here by default; the authors used 3).
      rngs: parameter initialisation keys.
    """

    def __init__(self, in_ch: int, out_ch: int, kernel: int, *, loc_hidden: int = 32,
                 loc_convs: int = 2, rngs: nnx.Rngs) -> None:
        self.kernel = kernel
        self.loc = AffinePredictor(in_ch, loc_hidden, num_convs=loc_convs, rngs=rngs)
        self.conv = nnx.Conv(in_ch, out_ch, (kernel, kernel), strides=kernel,
                             padding="VALID", use_bias=False, rngs=rngs)
        self.bn = nnx.BatchNorm(out_ch, momentum=BN_MOMENTUM, epsilon=BN_EPSILON, rngs=rngs)

    def __call__(self, x: jax.Array, *, train: bool = False,
                 fast: bool | None = None) -> jax.Array:
        """x: (B, H, W, in_ch) -> (B, H, W, out_ch).

        ``fast`` (None: ``layers.FAST_CONV_GRAD``): the stride-k 'VALID' conv over the tiled
        patches is one (B*H*W, k*k*C) x (k*k*C, out) GEMM on the untiled patches, so neither
        the tiled grid nor XLA's convolution backward is built; False: the reference path
        through ``nnx.Conv``. Same value and gradients (tests/test_fast_paths.py).
        """
        theta = self.loc(x)
        fast = layers.FAST_CONV_GRAD if fast is None else fast
        if fast and x.dtype == jnp.float32:
            patches = transformed_patches(x, theta, self.kernel)            # (B, H, W, k, k, C)
            y = jnp.einsum("bhwuvc,uvco->bhwo", patches, self.conv.kernel[...])
        else:
            y = self.conv(transformed_patch_grid(x, theta, self.kernel))
        return jax.nn.relu(self.bn(y, use_running_average=not train))


def conv_stn_block(in_ch: int, out_ch: int, kernel: int, rngs: nnx.Rngs, *,
                   loc_convs: int = 2) -> ConvSTNBN:
    """``layers.SpatialBlockFactory`` that builds a ``ConvSTNBN``."""
    return ConvSTNBN(in_ch, out_ch, kernel, loc_convs=loc_convs, rngs=rngs)
