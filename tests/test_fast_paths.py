"""Every fast path equals its reference path (values, BatchNorm state, gradients); no timing."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mvkp_jax.models.layers import ConvBN, pointwise_convbn_group
from mvkp_jax.models.pose_net import PoseInception


def _blocks():
    return {
        "pose_inception": lambda: PoseInception(12, 40, rngs=nnx.Rngs(0)),
    }


def _randomise_bn(module: nnx.Module, seed: int) -> None:
    """Non-trivial BatchNorm scale, bias and running statistics (init is 1 / 0)."""
    rng = np.random.default_rng(seed)
    for path, var in nnx.iter_graph(module):
        if isinstance(var, nnx.BatchNorm):
            c = var.num_features
            var.scale[...] = jnp.asarray(rng.uniform(0.5, 1.5, c), jnp.float32)
            var.bias[...] = jnp.asarray(rng.normal(0, 0.2, c), jnp.float32)
            var.mean[...] = jnp.asarray(rng.normal(0, 0.2, c), jnp.float32)
            var.var[...] = jnp.asarray(rng.uniform(0.5, 2.0, c), jnp.float32)


@pytest.mark.parametrize("name", list(_blocks()))
@pytest.mark.parametrize("train", [False, True])
def test_fused_pointwise_block_equals_reference(name, train):
    block = _blocks()[name]()
    _randomise_bn(block, 3)
    x = jnp.asarray(np.random.default_rng(0).standard_normal((2, 9, 7, 12)), jnp.float32)
    fast, ref = nnx.clone(block), nnx.clone(block)
    y_fast = jax.jit(lambda m, x: m.forward(x, train=train, fused=True))(fast, x)
    y_ref = jax.jit(lambda m, x: m.forward(x, train=train, fused=False))(ref, x)
    assert y_fast.shape == y_ref.shape
    np.testing.assert_allclose(np.asarray(y_fast), np.asarray(y_ref), rtol=1e-5, atol=1e-5)
    # BatchNorm running statistics move identically in training mode (unchanged in eval).
    s_fast, s_ref = nnx.state(fast, nnx.BatchStat), nnx.state(ref, nnx.BatchStat)
    for a, b in zip(jax.tree.leaves(s_fast), jax.tree.leaves(s_ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # The parameter tree is the module's own: nothing added by the fast path.
    assert (jax.tree.structure(nnx.state(fast, nnx.Param))
            == jax.tree.structure(nnx.state(block, nnx.Param)))


@pytest.mark.parametrize("name", list(_blocks()))
def test_fused_pointwise_block_gradients_equal_reference(name):
    block = _blocks()[name]()
    _randomise_bn(block, 4)
    x = jnp.asarray(np.random.default_rng(1).standard_normal((2, 6, 6, 12)), jnp.float32)
    w = jnp.asarray(np.random.default_rng(2).standard_normal((2, 6, 6, block.out_ch)),
                    jnp.float32)

    def grads(module, fused):
        def loss(m, x):
            return jnp.sum(w * m.forward(x, train=True, fused=fused))
        return nnx.jit(nnx.grad(loss, argnums=(0, 1)))(module, x)

    g_fast, g_ref = grads(nnx.clone(block), True), grads(nnx.clone(block), False)
    for a, b in zip(jax.tree.leaves(g_fast), jax.tree.leaves(g_ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)


def test_pointwise_group_vmaps_and_falls_back():
    blocks = [ConvBN(5, 3, 1, rngs=nnx.Rngs(0)), ConvBN(5, 4, 1, rngs=nnx.Rngs(1))]
    x = jnp.asarray(np.random.default_rng(0).standard_normal((3, 2, 4, 4, 5)), jnp.float32)
    fast = jax.vmap(lambda x: jnp.concatenate(pointwise_convbn_group(blocks, x), -1))(x)
    ref = jax.vmap(lambda x: jnp.concatenate([b(x) for b in blocks], -1))(x)
    np.testing.assert_allclose(np.asarray(fast), np.asarray(ref), rtol=1e-5, atol=1e-6)
    # A 3x3 block is not fusable: the per-block path runs (same result by construction).
    mixed = [blocks[0], ConvBN(5, 2, 3, rngs=nnx.Rngs(2))]
    out = pointwise_convbn_group(mixed, x[0])
    assert [o.shape[-1] for o in out] == [3, 2]


@pytest.mark.parametrize("kernel,stride,padding", [
    (3, 1, "SAME"), (7, 2, 3), (3, 2, 1), (3, 1, "VALID"), (5, 1, "SAME"), (3, 2, "SAME")])
def test_conv2d_gradients_equal_xla(kernel, stride, padding):
    block = ConvBN(5, 6, kernel, stride=stride, padding=padding, rngs=nnx.Rngs(0))
    x = jnp.asarray(np.random.default_rng(0).standard_normal((2, 13, 11, 5)), jnp.float32)
    y_ref = block.conv(x)
    y_fast = jax.jit(lambda x: block.convolve(x, fast_grad=True))(x)
    assert y_fast.shape == y_ref.shape
    np.testing.assert_allclose(np.asarray(y_fast), np.asarray(y_ref), rtol=1e-5, atol=1e-5)
    w = jnp.asarray(np.random.default_rng(1).standard_normal(y_ref.shape), jnp.float32)

    def grads(fast):
        def loss(m, x):
            return jnp.sum(w * m.convolve(x, fast_grad=fast))
        return jax.tree.leaves(nnx.jit(nnx.grad(loss, argnums=(0, 1)))(nnx.clone(block), x))

    g_fast, g_ref = grads(True), grads(False)
    assert len(g_fast) == len(g_ref)
    for a, b in zip(g_fast, g_ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)


def test_conv2d_vmap_and_second_use():
    from mvkp_jax.models.layers import _conv, conv2d
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.standard_normal((3, 2, 9, 9, 4)), jnp.float32)
    k = jnp.asarray(rng.standard_normal((3, 3, 4, 5)), jnp.float32)
    pads = ((1, 1), (1, 1))

    def loss(f):
        return lambda k, x: jnp.sum(jnp.sin(jax.vmap(lambda xi: f(xi, k, (1, 1), pads))(x)))

    np.testing.assert_allclose(np.asarray(jax.vmap(lambda xi: conv2d(xi, k, (1, 1), pads))(x)),
                               np.asarray(jax.vmap(lambda xi: _conv(xi, k, (1, 1), pads))(x)),
                               rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.grad(loss(conv2d), argnums=(0, 1))(k, x),
                    jax.grad(loss(_conv), argnums=(0, 1))(k, x)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("kernel", [3, 5])
def test_conv_stn_patch_gemm_equals_the_strided_conv(kernel):
    """ConvSTNBN's fast path (one GEMM on the untiled patches) against the reference stride-k
    conv over the tiled grid, with a non-identity affine: values and every gradient."""
    from mvkp_jax.models.conv_stn import ConvSTNBN

    block = ConvSTNBN(6, 10, kernel, rngs=nnx.Rngs(0))
    _randomise_bn(block, 5)
    rng = np.random.default_rng(6)
    last = block.loc.out
    last.kernel[...] = jnp.asarray(rng.normal(0, 0.3, last.kernel.shape), jnp.float32)
    x = jnp.asarray(rng.standard_normal((2, 7, 9, 6)), jnp.float32)
    w = jnp.asarray(rng.standard_normal((2, 7, 9, 10)), jnp.float32)
    graphdef, params, rest = nnx.split(block, nnx.Param, ...)

    def loss(params, x, fast):
        return jnp.sum(nnx.merge(graphdef, params, rest)(x, fast=fast) * w)

    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)), static_argnums=2)
    v_fast, g_fast = value_and_grad(params, x, True)
    v_ref, g_ref = value_and_grad(params, x, False)
    np.testing.assert_allclose(float(v_fast), float(v_ref), rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g_fast), jax.tree.leaves(g_ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-4)
    y_fast = jax.jit(lambda m, x: m(x, fast=True))(block, x)
    y_ref = jax.jit(lambda m, x: m(x, fast=False))(block, x)
    np.testing.assert_allclose(np.asarray(y_fast), np.asarray(y_ref), rtol=1e-5, atol=1e-5)
