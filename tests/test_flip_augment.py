"""The training-time mirror flip: images and labels flip together, the loss of a flipped batch
is the loss of the batch mirrored by hand, and the frozen-encoder cache keeps each copy's
labels."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from experiments.configs import smoke
from mvkp_jax import losses
from mvkp_jax.errors import ConfigError
from mvkp_jax.geometry import mirror_angles
from mvkp_jax.model_config import baseline_config, pose_bins
from mvkp_jax.models.pose_model import ViewpointBaseline
from mvkp_jax.train import feature_cache
from mvkp_jax.train import pose as stage2
from mvkp_jax.train.augment import mirror_pose_labels, random_mirror
from mvkp_jax.train.config_checks import validate_config


def _angles(n, seed=0):
    rng = np.random.default_rng(seed)
    angles = np.stack([rng.uniform(0, 360, n), rng.uniform(-80, 80, n),
                       rng.uniform(-25, 25, n)], -1).astype(np.float32)
    angles[0] = (0.0, 10.0, 0.0)  # azimuth 0 must stay 0, not become 360
    return angles


def test_mirror_pose_labels_is_geometry_mirror_angles():
    angles = _angles(64)
    got = np.asarray(mirror_pose_labels(jnp.asarray(angles)))
    np.testing.assert_allclose(got, mirror_angles(angles), atol=1e-4)
    assert np.all((got[:, 0] >= 0) & (got[:, 0] < 360))


def test_random_mirror_flips_image_and_label_together():
    rng = np.random.default_rng(1)
    images = rng.uniform(0, 1, (32, 6, 5, 3)).astype(np.float32)
    angles = _angles(32, seed=1)
    key = jax.random.key(0)
    same_i, same_a = random_mirror(key, jnp.asarray(images), jnp.asarray(angles), prob=0.0)
    np.testing.assert_array_equal(same_i, images)
    np.testing.assert_array_equal(same_a, angles)
    all_i, all_a = random_mirror(key, jnp.asarray(images), jnp.asarray(angles), prob=1.0)
    np.testing.assert_array_equal(all_i, images[:, :, ::-1])  # column u -> W - 1 - u
    np.testing.assert_allclose(all_a, mirror_angles(angles), atol=1e-4)
    half_i, half_a = map(np.asarray, random_mirror(key, jnp.asarray(images),
                                                   jnp.asarray(angles), prob=0.5))
    flipped = np.all(half_i == images[:, :, ::-1], axis=(1, 2, 3))
    kept = np.all(half_i == images, axis=(1, 2, 3))
    assert np.all(flipped ^ kept) and 0 < flipped.sum() < 32
    np.testing.assert_allclose(half_a[flipped], mirror_angles(angles[flipped]), atol=1e-4)
    np.testing.assert_array_equal(half_a[kept], angles[kept])


def test_flipped_loss_is_the_loss_of_the_batch_mirrored_by_hand():
    config = smoke.get_config()
    bins = pose_bins(config)
    model = ViewpointBaseline(baseline_config(config), rngs=nnx.Rngs(0))
    size = int(config.data.image_size)
    images = np.random.default_rng(2).uniform(0, 1, (4, size, size, 3)).astype(np.float32)
    angles = _angles(4, seed=2)
    pose_loss = losses.get_pose_loss("render_for_cnn")
    flipped = stage2.make_baseline_loss_fn(pose_loss, bins, flip_prob=1.0)
    plain = stage2.make_baseline_loss_fn(pose_loss, bins)
    key = jax.random.key(5)
    got, _ = flipped(model, {"image": jnp.asarray(images), "angles": jnp.asarray(angles)}, key)
    want, _ = plain(model, {"image": jnp.asarray(images[:, :, ::-1].copy()),
                            "angles": jnp.asarray(mirror_angles(angles), jnp.float32)}, key)
    unflipped, _ = plain(model, {"image": jnp.asarray(images), "angles": jnp.asarray(angles)},
                         key)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert not np.isclose(float(got), float(unflipped))


def test_cache_copies_hold_mirrored_maps_and_labels():
    n, copies = 6, 3
    flips = feature_cache.draw_flips(copies, n, prob=0.5, seed=0)
    assert not flips[0].any() and flips[1:].any() and not flips[1:].all()
    np.testing.assert_array_equal(flips, feature_cache.draw_flips(copies, n, prob=0.5, seed=0))
    images = np.random.default_rng(3).uniform(0, 1, (n, 4, 4, 3)).astype(np.float32)
    encode = jax.jit(lambda x: x[:, ::2, ::2, :2] * 2.0)  # a stand-in "encoder", not symmetric
    augment = {"color_prob": 0.0, "color_range": (1.0, 1.0), "resize_prob": 0.0,
               "resize_fractions": (0.5,)}  # identity draws: only the flips differ
    maps = feature_cache.encode_copies(encode, images, copies=copies, augment=augment, seed=0,
                                       dtype="float32", batch_size=4, flips=flips)
    for k in range(copies):
        want = np.where(flips[k][:, None, None, None], images[:, :, ::-1], images)
        np.testing.assert_allclose(maps[k], np.asarray(encode(jnp.asarray(want))), atol=1e-6)
    angles = _angles(n, seed=3)
    per_copy = feature_cache.copy_angles(angles, flips)
    assert per_copy.shape == (copies, n, 3)
    np.testing.assert_allclose(per_copy[flips], mirror_angles(angles)[np.nonzero(flips)[1]],
                               atol=1e-4)
    np.testing.assert_array_equal(per_copy[~flips], angles[np.nonzero(~flips)[1]])
    # Each batch row gets the labels of the very copy its map was drawn from.
    tagged = np.arange(copies * n, dtype=np.float32).reshape(copies, n, 1, 1, 1)
    cached = feature_cache.CachedPoseFeatures(tagged, per_copy, batch_size=4, seed=0)
    for step in range(5):
        batch = cached.batch(step)
        k, i = np.divmod(batch["query_desc"].ravel().astype(int), n)
        np.testing.assert_array_equal(batch["angles"], per_copy[k, i])
    with pytest.raises(ValueError, match="flips must have shape"):
        feature_cache.encode_copies(encode, images, copies=2, augment=augment, seed=0,
                                    dtype="float32", flips=flips)
    with pytest.raises(ValueError, match="angles of shape"):
        feature_cache.CachedPoseFeatures(tagged, angles[:4], batch_size=4, seed=0)


def test_flip_prob_is_checked_and_keys_the_cache():
    config = smoke.get_config()
    config.data.augment.flip_prob = 1.5
    with pytest.raises(ConfigError, match="flip_prob"):
        validate_config(config)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        feature_cache.draw_flips(2, 3, prob=-0.1, seed=0)
    kw = {"encoder_state": {"w": np.zeros(2)}, "template_desc": np.zeros((1, 2, 2)),
          "data_digest": "d", "image_size": 32, "copies": 2, "augment": None, "seed": 0,
          "dtype": "float16"}
    assert feature_cache.cache_key(**kw) == feature_cache.cache_key(**kw, flip_prob=0.0)
    assert feature_cache.cache_key(**kw) != feature_cache.cache_key(**kw, flip_prob=0.5)
