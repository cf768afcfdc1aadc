"""The encoder's optional global context (``EncoderConfig.global_context``), against NumPy."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mvkp_jax.models.encoder import DescriptorEncoder, EncoderConfig

_CONFIG = EncoderConfig(width=0.125, descriptor_dim=8, input_size=32, global_context=True)


def _encoder() -> DescriptorEncoder:
    return DescriptorEncoder(_CONFIG, rngs=nnx.Rngs(0))


def test_head_sees_pooled_context_and_cell_position_as_numpy_computes_them():
    enc = _encoder()
    images = jax.random.uniform(jax.random.key(1), (2, 32, 32, 3))
    feats = np.asarray(enc.features(images))
    b, h, w, f = feats.shape
    ck = np.asarray(enc.context.kernel[...])[0, 0]          # (F, C)
    cb = np.asarray(enc.context.bias[...])
    pooled = np.maximum(feats @ ck + cb, 0.0).mean(axis=(1, 2))  # (B, C)
    ys, xs = np.meshgrid(np.linspace(-1, 1, h), np.linspace(-1, 1, w), indexing="ij")
    head_in = np.concatenate([feats, np.broadcast_to(pooled[:, None, None], (b, h, w, ck.shape[1])),
                              np.broadcast_to(np.stack([xs, ys], -1), (b, h, w, 2))], -1)
    hk = np.asarray(enc.head.kernel[...])[0, 0]
    raw = head_in @ hk + np.asarray(enc.head.bias[...])
    want = raw / np.linalg.norm(raw, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(enc(images)), want, atol=2e-5)


def test_context_makes_a_cell_depend_on_the_whole_image_and_its_position():
    config = EncoderConfig(width=0.125, descriptor_dim=8, input_size=128)
    enc = DescriptorEncoder(dataclasses.replace(config, global_context=True), rngs=nnx.Rngs(0))
    plain = DescriptorEncoder(config, rngs=nnx.Rngs(0))
    base = jnp.full((1, 128, 128, 3), 0.5)
    changed = base.at[:, 112:, 112:, :].set(1.0)
    # The corner lies outside the top-left cell's receptive field: its features do not move...
    np.testing.assert_array_equal(np.asarray(plain.features(changed))[0, 0, 0],
                                  np.asarray(plain.features(base))[0, 0, 0])
    # ... but its descriptor does, through the pooled context.
    assert np.abs(np.asarray(enc(changed) - enc(base))[0, 0, 0]).max() > 1e-4
    # A uniform image gives the same features at interior cells; the position channels still
    # tell two of them apart.
    feats = np.asarray(plain.features(base))[0]
    np.testing.assert_allclose(feats[10, 12], feats[10, 20], atol=1e-6)
    out = np.asarray(enc(base))[0]
    assert np.abs(out[10, 12] - out[10, 20]).max() > 1e-4


def test_default_encoder_has_no_context_layer_and_the_same_head_width():
    plain = DescriptorEncoder(EncoderConfig(width=0.125, descriptor_dim=8), rngs=nnx.Rngs(0))
    assert not hasattr(plain, "context")
    assert plain.head.kernel[...].shape[2] == plain.feature_dim
    assert _encoder().head.kernel[...].shape[2] == plain.feature_dim + max(8, plain.feature_dim // 4) + 2
