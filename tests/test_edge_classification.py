"""Stage 1's auxiliary edge classification (``descriptor.edge_classification_weight``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mvkp_jax import model_config
from mvkp_jax.configs import default
from mvkp_jax.errors import ConfigError
from mvkp_jax.keypoints import get_schema
from mvkp_jax.models.encoder import DescriptorEncoder, EncoderConfig
from mvkp_jax.train.descriptor import edge_classification_loss, make_descriptor_loss_fn


def test_loss_is_the_numpy_cross_entropy_over_interior_valid_points():
    rng = np.random.default_rng(0)
    b, e, ppe = 2, 3, 4
    logits = rng.normal(size=(b, e * ppe, e)).astype(np.float32)
    valid = rng.random((b, e * ppe)) > 0.3
    ce, acc = edge_classification_loss(jnp.asarray(logits), jnp.asarray(valid), ppe)
    labels = np.arange(e * ppe) // ppe
    interior = (np.arange(e * ppe) % ppe > 0) & (np.arange(e * ppe) % ppe < ppe - 1)
    logp = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    rows = [(i, p) for i in range(b) for p in range(e * ppe) if valid[i, p] and interior[p]]
    want_ce = np.mean([-logp[i, p, labels[p]] for i, p in rows])
    want_acc = np.mean([np.argmax(logits[i, p]) == labels[p] for i, p in rows])
    assert float(ce) == pytest.approx(want_ce, rel=1e-5)
    assert float(acc) == pytest.approx(want_acc)
    with pytest.raises(ValueError, match="skeleton points"):
        edge_classification_loss(jnp.asarray(logits[:, :-1]), jnp.asarray(valid[:, :-1]), ppe)


def test_config_weight_adds_the_head_and_refuses_dense_supervision():
    c = default.get_config()
    assert model_config.encoder_config(c).edge_classes == 0
    c.descriptor.edge_classification_weight = 0.1
    assert model_config.encoder_config(c).edge_classes == len(get_schema("chair").edges)
    c.descriptor.supervision = "dense"
    with pytest.raises(ConfigError, match="skeleton"):
        model_config.encoder_config(c)
    c.descriptor.supervision = "skeleton"
    c.descriptor.edge_classification_weight = -1.0
    with pytest.raises(ConfigError, match=">= 0"):
        model_config.encoder_config(c)


def test_loss_fn_adds_the_weighted_term_and_its_gradient_reaches_the_head():
    e, ppe, b = 2, 3, 2
    enc = DescriptorEncoder(EncoderConfig(width=0.125, descriptor_dim=8, edge_classes=e),
                            rngs=nnx.Rngs(0))
    rng = np.random.default_rng(1)
    batch = {"image1": jnp.asarray(rng.random((b, 32, 32, 3)), jnp.float32),
             "image2": jnp.asarray(rng.random((b, 32, 32, 3)), jnp.float32),
             "points1": jnp.asarray(rng.uniform(2, 30, (b, e * ppe, 2)), jnp.float32),
             "points2": jnp.asarray(rng.uniform(2, 30, (b, e * ppe, 2)), jnp.float32),
             "valid": jnp.ones((b, e * ppe), bool)}

    def fake_contrastive(d1, d2, p1, p2, valid, key, *, stride):
        return jnp.float32(0.5), {}

    plain = make_descriptor_loss_fn(fake_contrastive, stride=4)
    weighted = make_descriptor_loss_fn(fake_contrastive, stride=4, edge_weight=2.0,
                                       points_per_edge=ppe)
    key = jax.random.key(0)
    loss0, _ = plain(enc, batch, key)
    loss1, aux = weighted(enc, batch, key)
    assert float(loss0) == pytest.approx(0.5)
    assert float(loss1) == pytest.approx(0.5 + 2.0 * float(aux["edge_ce"]), rel=1e-5)
    grads = nnx.grad(lambda m: weighted(m, batch, key)[0])(enc)
    assert np.abs(np.asarray(grads.edge_head.kernel[...])).max() > 0
