"""The frozen-encoder feature cache gives the uncached stage 2's logits and loss, is keyed by
everything it depends on, and is rebuilt, never reused, when one of them changes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from experiments.configs import smoke
from mvkp_jax import losses
from mvkp_jax import workdir as wd
from mvkp_jax.data.sampling import ArrayDataset
from mvkp_jax.model_config import pose_bins, pose_model_config
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train import feature_cache
from mvkp_jax.train import pose as stage2

AUGMENT = {"color_prob": 0.5, "color_range": (0.8, 1.2), "resize_prob": 0.5,
           "resize_fractions": (0.25, 0.5)}


def _model_and_inputs(seed=0, b=4):
    config = smoke.get_config()
    model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(seed))
    rng = np.random.default_rng(seed)
    size = int(config.data.image_size)
    images = rng.uniform(0, 1, (b, size, size, 3)).astype(np.float32)
    m, n = model.num_views, model.num_keypoints
    t_images = rng.uniform(0, 1, (m, size, size, 3)).astype(np.float32)
    t_kp = rng.uniform(4, size - 4, (m, n, 2)).astype(np.float32)
    template_desc = model.template_descriptors(jnp.asarray(t_images), jnp.asarray(t_kp))
    return config, model, images, template_desc


def test_cached_float16_logits_match_the_uncached_path():
    _, model, images, template_desc = _model_and_inputs()
    direct = model(jnp.asarray(images), template_desc)
    encoded = feature_cache.encode_copies(lambda x: model.encoder(x), images, copies=1,
                                          augment=None, seed=0, dtype="float16", batch_size=4)
    assert encoded.dtype == np.float16 and encoded.shape[:2] == (1, 4)
    cached = model.pose_logits(jnp.asarray(encoded[0]).astype(jnp.float32), template_desc)
    for head in direct:
        scale = float(jnp.abs(direct[head]).max())
        np.testing.assert_allclose(cached[head], direct[head], atol=2e-3 * scale)
        np.testing.assert_array_equal(jnp.argmax(cached[head], -1), jnp.argmax(direct[head], -1))
    exact = feature_cache.encode_copies(lambda x: model.encoder(x), images, copies=1,
                                        augment=None, seed=0, dtype="float32", batch_size=4)
    full = model.pose_logits(jnp.asarray(exact[0]), template_desc)
    for head in direct:
        np.testing.assert_allclose(full[head], direct[head], rtol=1e-5, atol=1e-5)


def test_cached_loss_equals_the_frozen_stage2_loss():
    config, model, images, template_desc = _model_and_inputs(seed=1)
    bins = pose_bins(config)
    pose_loss = losses.get_pose_loss("render_for_cnn")
    angles = np.array([[10, 5, 0], [200, 20, -3], [90, 0, 4], [300, 40, 1]], np.float32)
    uncached = stage2.make_pose_loss_fn(pose_loss, bins, finetune_encoder=False, augment=None)
    cached = feature_cache.make_cached_pose_loss_fn(pose_loss, bins)
    key = jax.random.key(3)
    want, _ = uncached(model, {"image": jnp.asarray(images), "angles": angles,
                               "template_desc": template_desc}, key)
    # The uncached loss splits its key (augmentation, dropout): give the cached one the
    # dropout half, so both drop the same units.
    _, k_drop = jax.random.split(key)
    desc = feature_cache.encode_copies(lambda x: model.encoder(x), images, copies=1,
                                       augment=None, seed=0, dtype="float32", batch_size=4)[0]
    got, _ = cached(model, {"query_desc": desc, "angles": angles,
                            "template_desc": template_desc}, k_drop)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_copies_are_clean_then_augmented_and_seeded():
    _, model, images, _ = _model_and_inputs(seed=2)
    encode = jax.jit(lambda x: model.encoder(x))
    a = feature_cache.encode_copies(encode, images, copies=3, augment=AUGMENT, seed=0,
                                    dtype="float32", batch_size=4)
    again = feature_cache.encode_copies(encode, images, copies=3, augment=AUGMENT, seed=0,
                                        dtype="float32", batch_size=4)
    other = feature_cache.encode_copies(encode, images, copies=3, augment=AUGMENT, seed=1,
                                        dtype="float32", batch_size=4)
    np.testing.assert_allclose(a[0], np.asarray(encode(jnp.asarray(images))), atol=1e-6)
    np.testing.assert_array_equal(a, again)
    assert not np.allclose(a[1], a[2]) and not np.allclose(a[1], other[1])


def _key(encoder_state, template_desc, digest="d", **over):
    kw = {"image_size": 48, "copies": 2, "augment": AUGMENT, "seed": 0, "dtype": "float16"}
    kw.update(over)
    return feature_cache.cache_key(encoder_state=encoder_state, template_desc=template_desc,
                                   data_digest=digest, **kw)


def test_key_changes_with_every_input_and_the_cache_is_rebuilt(tmp_path):
    _, model, _, template_desc = _model_and_inputs(seed=4)
    _, params, rest = nnx.split(model.encoder, nnx.Param, ...)
    base = _key((params, rest), template_desc)
    assert base == _key((params, rest), template_desc)
    bumped = jax.tree.map(lambda x: x, params)
    leaf_path, _ = jax.tree_util.tree_leaves_with_path(bumped)[0]
    bumped = jax.tree_util.tree_map_with_path(
        lambda p, x: x + 1e-3 if p == leaf_path else x, bumped)
    changed = [_key((bumped, rest), template_desc), _key((params, rest), template_desc + 1e-3),
               _key((params, rest), template_desc, digest="e"),
               _key((params, rest), template_desc, image_size=64),
               _key((params, rest), template_desc, copies=3),
               _key((params, rest), template_desc, seed=1),
               _key((params, rest), template_desc, dtype="float32"),
               _key((params, rest), template_desc, augment={**AUGMENT, "color_prob": 0.1})]
    assert len(set(changed + [base])) == len(changed) + 1

    calls = []

    def build():
        calls.append(1)
        return {"features": np.ones((1, 2, 3, 3, 4), np.float16), "angles": np.zeros((2, 3))}

    _, built = feature_cache.load_or_build(tmp_path, base, build)
    _, again = feature_cache.load_or_build(tmp_path, base, build)
    _, new = feature_cache.load_or_build(tmp_path, changed[0], build)  # new encoder: rebuilt
    assert (built, again, new) == (True, False, True) and len(calls) == 2
    path = wd.cache_dir(tmp_path) / f"stage2_features_{base}.npz"
    path.write_bytes(b"not an npz")  # corrupt: rebuilt, not read
    _, rebuilt = feature_cache.load_or_build(tmp_path, base, build)
    assert rebuilt and len(calls) == 3


def test_dataset_digest_sees_one_changed_pixel():
    rng = np.random.default_rng(0)
    arrays = {"image": rng.uniform(0, 1, (5, 8, 8, 3)).astype(np.float32),
              "angles": rng.uniform(0, 90, (5, 3)).astype(np.float32)}
    d1, got = feature_cache.dataset_digest(ArrayDataset(arrays), chunk=2)
    np.testing.assert_array_equal(got["image"], arrays["image"])
    arrays["image"][3, 2, 2, 1] += 1e-3
    d2, _ = feature_cache.dataset_digest(ArrayDataset(arrays), chunk=2)
    assert d1 != d2


def test_batches_follow_the_step_and_seed():
    feats = np.arange(2 * 10 * 1 * 1 * 1, dtype=np.float16).reshape(2, 10, 1, 1, 1)
    angles = np.arange(30, dtype=np.float32).reshape(10, 3)
    a = feature_cache.CachedPoseFeatures(feats, angles, batch_size=4, seed=0)
    b = feature_cache.CachedPoseFeatures(feats, angles, batch_size=4, seed=1)
    np.testing.assert_array_equal(a.batch(3)["query_desc"], a.batch(3)["query_desc"])
    assert not np.array_equal(a.batch(3)["query_desc"], b.batch(3)["query_desc"])
    batch = a.batch(5)
    # the angles belong to the images whose maps were drawn (whichever copy)
    image_index = (batch["query_desc"].ravel().astype(int)) % 10
    np.testing.assert_array_equal(batch["angles"], angles[image_index])
