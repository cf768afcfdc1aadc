"""Stage-1 image warps (mvkp_jax.train.warp): the points move where their pixels went."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mvkp_jax import losses
from mvkp_jax.train import descriptor as stage1
from mvkp_jax.train import warp

SETTINGS = dict(scale=0.2, shear=0.15, elastic=0.05)


def _coordinate_images(b, h, w):
    """Each pixel holds its own centre (x, y): bilinear sampling of it is exact."""
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    image = np.stack([xs, ys, np.zeros_like(xs)], -1).astype(np.float32)
    return np.repeat(image[None], b, 0)


def _points(b, p, lo, hi, seed=0):
    return np.random.default_rng(seed).uniform(lo, hi, (b, p, 2)).astype(np.float32)


def test_a_warped_point_lands_on_the_pixel_that_shows_it():
    """In a coordinate image, the warped image at a moved point reads the point's original
    position: the image and its points went through the same warp."""
    b, h, w = 6, 48, 64
    images = _coordinate_images(b, h, w)
    points = _points(b, 30, 12, 36)
    valid = np.ones((b, 30), bool)
    out, moved, out_valid = warp.random_warp(jax.random.key(3), images, points, valid,
                                             prob=1.0, **SETTINGS)
    assert out.shape == images.shape and moved.shape == points.shape
    assert np.abs(np.asarray(moved) - points).max() > 1.0  # it did move them
    m = np.asarray(moved)
    inside = np.asarray(out_valid)
    assert inside.mean() > 0.8
    for i in range(b):
        for (x, y) in m[i][inside[i]]:
            # Bilinear read of the output (pixel centres at +0.5) at the moved point.
            col, row = x - 0.5, y - 0.5
            c0, r0 = int(np.floor(col)), int(np.floor(row))
            fc, fr = col - c0, row - r0
            img = np.asarray(out[i])
            val = ((1 - fr) * ((1 - fc) * img[r0, c0] + fc * img[r0, c0 + 1])
                   + fr * ((1 - fc) * img[r0 + 1, c0] + fc * img[r0 + 1, c0 + 1]))
            orig = points[i][np.all(np.isclose(m[i], (x, y)), -1)][0]
            # The warp is smooth, so within one pixel it is nearly linear.
            np.testing.assert_allclose(val[:2], orig, atol=0.05)


def test_an_affine_warp_matches_the_hand_derived_inverse():
    """With no bend, T(q) = c + A (q - c), so a point p moves to c + A^-1 (p - c)."""
    params = warp.draw_warps(jax.random.key(0), 4, prob=1.0, scale=0.3, shear=0.2, elastic=0.0)
    params.pop("apply")
    centre = jnp.array([20.0, 16.0])
    p = _points(1, 10, 0, 32)[0]
    for i in range(4):
        one = {k: v[i] for k, v in params.items()}
        a = np.asarray(one["matrix"], np.float64)
        expected = np.asarray(centre) + (p - np.asarray(centre)) @ np.linalg.inv(a).T
        got = warp.moved_points(one, jnp.asarray(p), centre, 40.0)
        np.testing.assert_allclose(got, expected, atol=1e-4)


def test_the_inverse_is_exact_for_the_strongest_allowed_bend():
    b = 16
    params = warp.draw_warps(jax.random.key(1), b, prob=1.0, scale=0.2, shear=0.1,
                             elastic=0.087)
    params.pop("apply")
    assert warp.contraction(0.2, 0.1, 0.087) < warp.MAX_CONTRACTION
    centre, side = jnp.array([32.0, 32.0]), 64.0
    p = jnp.asarray(_points(1, 50, 0, 64)[0])
    for i in range(b):
        one = {k: v[i] for k, v in params.items()}
        q = warp.moved_points(one, p, centre, side)
        np.testing.assert_allclose(warp.source_positions(one, q, centre, side), p, atol=1e-2)


def test_prob_zero_is_the_identity_and_prob_draws_per_image():
    b = 400
    images = np.random.default_rng(0).random((b, 8, 8, 3)).astype(np.float32)
    points = _points(b, 3, 1, 7)
    valid = np.random.default_rng(1).random((b, 3)) > 0.3
    out = warp.random_warp(jax.random.key(0), images, points, valid, prob=0.0, **SETTINGS)
    for got, want in zip(out, (images, points, valid)):
        np.testing.assert_array_equal(np.asarray(got), want)
    out, moved, _ = warp.random_warp(jax.random.key(0), images, points, valid, prob=0.3,
                                     **SETTINGS)
    changed = np.any(np.asarray(out) != images, axis=(1, 2, 3))
    assert abs(changed.mean() - 0.3) < 5 * np.sqrt(0.3 * 0.7 / b)
    # The unwarped images keep their points exactly.
    np.testing.assert_array_equal(np.asarray(moved)[~changed], points[~changed])


def test_points_warped_out_of_the_image_become_invalid_and_padding_stays_put():
    images = _coordinate_images(2, 16, 16)
    # A strong shrink (A = e^-0.5 per axis in the draw with prob 1) pushes edge points out.
    points = np.array([[[0.2, 0.2], [8.0, 8.0], [np.nan, np.nan]]] * 2, np.float32)
    valid = np.array([[True, True, False]] * 2)
    params = warp.draw_warps(jax.random.key(0), 2, prob=1.0, scale=0.5, shear=0.0,
                             elastic=0.0)
    _, moved, out_valid = warp.random_warp(jax.random.key(0), images, points, valid, prob=1.0,
                                           scale=0.5, shear=0.0, elastic=0.0)
    moved, out_valid = np.asarray(moved), np.asarray(out_valid)
    assert np.isnan(moved[:, 2]).all() and not out_valid[:, 2].any()
    for i in range(2):
        a = np.asarray(params["matrix"][i])
        expected = 8.0 + (points[i, 0] - 8.0) @ np.linalg.inv(a).T
        inside = bool(np.all((expected >= 0) & (expected <= 16)))
        assert out_valid[i, 0] == inside
        assert out_valid[i, 1]  # the centre stays


@pytest.mark.parametrize("kwargs, field", [
    (dict(prob=1.5, **SETTINGS), "prob"),
    (dict(prob=0.5, scale=-0.1, shear=0.1, elastic=0.01), "scale"),
    (dict(prob=0.5, scale=0.1, shear=float("nan"), elastic=0.01), "shear"),
    (dict(prob=0.5, scale=0.2, shear=0.15, elastic=0.2), "too strong"),
])
def test_bad_settings_are_refused_by_name(kwargs, field):
    with pytest.raises(ValueError, match=field):
        warp.check_warp(**kwargs)


def test_the_stage_1_loss_sees_the_warped_image_and_points():
    """make_descriptor_loss_fn(warp=...) equals the loss on random_warp's output with the key
    it splits off; prob 0 equals no warp (the same key use as before the option)."""
    contrastive = losses.get_loss("contrastive", hard_fraction=0.0)
    rng = np.random.default_rng(0)
    batch = {"image1": rng.random((2, 32, 32, 3), np.float32),
             "image2": rng.random((2, 32, 32, 3), np.float32),
             "points1": _points(2, 6, 6, 26, 1), "points2": _points(2, 6, 6, 26, 2),
             "valid": np.ones((2, 6), bool)}

    def encoder(images, train):
        # A fixed, position-dependent unit-norm map at stride 4: 8 x 8 cells of 32 px.
        pooled = jax.image.resize(images, (images.shape[0], 8, 8, 3), "linear")
        feats = jnp.concatenate([pooled, 1.0 - pooled], axis=-1)       # d = 6, not RGB
        return feats / jnp.linalg.norm(feats, axis=-1, keepdims=True)

    key = jax.random.key(5)
    settings = dict(prob=1.0, **SETTINGS)
    got, _ = stage1.make_descriptor_loss_fn(contrastive, stride=4, warp=settings)(
        encoder, batch, key)
    k_aug, k_loss = jax.random.split(key)
    _, k_warp = jax.random.split(k_aug)
    img, pts, val = warp.random_warp(k_warp, batch["image1"], batch["points1"],
                                     batch["valid"], **settings)
    desc = encoder(jnp.concatenate([img, batch["image2"]]), True)
    want, _ = contrastive(desc[:2], desc[2:], pts, batch["points2"], val, k_loss, stride=4)
    np.testing.assert_allclose(got, want, rtol=1e-6)

    off, _ = stage1.make_descriptor_loss_fn(contrastive, stride=4,
                                            warp=dict(settings, prob=0.0))(encoder, batch, key)
    plain, _ = stage1.make_descriptor_loss_fn(contrastive, stride=4)(encoder, batch, key)
    assert float(off) == float(plain)
    assert float(got) != float(plain)


def test_the_config_reads_the_warp_and_old_configs_read_it_off():
    from experiments.configs import quick
    from mvkp_jax import stages
    from mvkp_jax.errors import ConfigError

    config = quick.get_config()
    assert stages._warp(config) == warp.WARP_DEFAULTS and warp.WARP_DEFAULTS["prob"] == 0.0
    config.descriptor.warp.prob = 0.75
    assert stages._warp(config)["prob"] == 0.75
    config.descriptor.warp.elastic = 0.3
    with pytest.raises(ConfigError, match="too strong"):
        stages._warp(config)
    del config.descriptor["warp"]  # a workdir's config.json from before the option
    assert stages._warp(config) == warp.WARP_DEFAULTS
