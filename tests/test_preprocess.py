"""Tests for mvkp_jax.preprocess: boxes, crop + resize of images and keypoints, dtypes."""

import numpy as np
import pytest

from mvkp_jax import preprocess as pp


def test_box_from_mask_uses_pixel_edges():
    mask = np.zeros((10, 12), bool)
    mask[2:5, 3:8] = True  # rows 2..4, cols 3..7
    assert pp.box_from_mask(mask) == (3.0, 2.0, 8.0, 5.0)
    with pytest.raises(ValueError, match="empty"):
        pp.box_from_mask(np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        pp.box_from_mask(np.ones((4, 4, 1), bool))


def test_box_from_points_ignores_invalid_and_nan():
    xy = np.array([[1.0, 2.0], [5.0, 9.0], [100.0, -50.0], [np.nan, 0.0]])
    valid = np.array([True, True, False, True])
    assert pp.box_from_points(xy, valid) == (1.0, 2.0, 5.0, 9.0)
    with pytest.raises(ValueError, match="no valid point"):
        pp.box_from_points(xy, np.zeros(4, bool))


def test_keypoints_follow_hand_computed_transform():
    # Box 40 x 20 -> out 80: scale 2, the 40-pixel-high crop is centred (20 rows pad above).
    box = (10.0, 20.0, 50.0, 40.0)
    kp = np.array([[10.0, 20.0], [50.0, 40.0], [30.5, 25.5]])
    img = np.zeros((60, 60, 3), np.uint8)
    _, out_kp, t = pp.crop_and_resize(img, box, 80, kp)
    np.testing.assert_allclose(out_kp, [[0.0, 20.0], [80.0, 60.0], [41.0, 31.0]])
    assert t.scale == 2.0 and t.offset == (-20.0, -20.0)


def test_image_pixel_lands_where_its_keypoint_goes():
    img = np.zeros((60, 60), np.uint8)
    img[25, 30] = 255  # centre (30.5, 25.5) -> (41, 31) in the crop
    crop, _, _ = pp.crop_and_resize(img, (10, 20, 50, 40), 80, interpolation="nearest")
    expected = np.zeros((80, 80), np.uint8)
    expected[30:32, 40:42] = 255
    np.testing.assert_array_equal(crop, expected)


def test_padding_is_zero_even_where_the_image_has_content():
    img = np.full((60, 60, 3), 7, np.uint8)
    crop, _, _ = pp.crop_and_resize(img, (10, 20, 50, 40), 80)
    assert crop.shape == (80, 80, 3) and crop.dtype == np.uint8
    assert np.all(crop[20:60] == 7)
    assert np.all(crop[:20] == 0) and np.all(crop[60:] == 0)


def test_box_outside_image_is_zero_filled():
    img = np.ones((10, 10, 1), np.float32)
    crop, _, t = pp.crop_and_resize(img, (-10.0, 0.0, 10.0, 10.0), 20)
    assert crop.shape == (20, 20, 1) and crop.dtype == np.float32
    assert t.scale == 1.0
    np.testing.assert_array_equal(crop[5:15, 10:], 1.0)
    np.testing.assert_array_equal(crop[5:15, :10], 0.0)
    np.testing.assert_array_equal(crop[:5], 0.0)


def test_shrinking_antialiases():
    checker = ((np.indices((64, 64)).sum(0) % 2) * 255).astype(np.uint8)
    crop, _, _ = pp.crop_and_resize(checker, (0, 0, 64, 64), 16)
    np.testing.assert_allclose(crop.astype(float), 127.5, atol=1.0)
    # A block's centroid still lands on its transformed centroid.
    img = np.zeros((200, 300), np.float32)
    img[60:100, 140:180] = 1.0
    crop, (cx, cy), _ = pp.crop_and_resize(img, (37, 21, 251, 190), 48, np.array([160.0, 80.0]))
    ys, xs = np.indices(crop.shape) + 0.5
    w = crop / crop.sum()
    np.testing.assert_allclose([(xs * w).sum(), (ys * w).sum()], [cx, cy], atol=0.25)


def test_bool_mask_stays_bool():
    mask = np.zeros((30, 30), bool)
    mask[10:20, 5:25] = True
    crop, _, _ = pp.crop_and_resize(mask, pp.box_from_mask(mask), 40)
    assert crop.dtype == bool
    assert pp.box_from_mask(crop) == (0.0, 10.0, 40.0, 30.0)


@pytest.mark.parametrize("box", [(0, 0, 5.5, 3), (-3.2, 7.1, 11.9, 8.0), (100, 100, 101, 140)])
def test_invert_apply_round_trip(box):
    t = pp.crop_transform(box, 224)
    xy = np.random.default_rng(0).uniform(-500, 500, size=(7, 3, 2))
    np.testing.assert_allclose(t.invert(t.apply(xy)), xy, atol=1e-9)
    # The box's long side spans the whole output and its centre maps to the centre.
    corners = t.apply([[box[0], box[1]], [box[2], box[3]]])
    np.testing.assert_allclose(max(corners[1] - corners[0]), 224.0)
    np.testing.assert_allclose(corners.mean(0), [112.0, 112.0])


def test_bad_arguments_raise():
    img = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="x2 > x1"):
        pp.crop_and_resize(img, (5, 0, 5, 4), 8)
    with pytest.raises(ValueError, match="finite"):
        pp.crop_and_resize(img, (0, 0, np.nan, 4), 8)
    with pytest.raises(ValueError, match="interpolation"):
        pp.crop_and_resize(img, (0, 0, 4, 4), 8, interpolation="bicubicx")
    with pytest.raises(ValueError, match="out_size"):
        pp.crop_and_resize(img, (0, 0, 4, 4), 0)


def test_to_float_image_conversions():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3) * 10
    out = pp.to_float_image(rgb)
    assert out.dtype == np.float32 and out.shape == (2, 3, 3)
    np.testing.assert_allclose(out, rgb / 255.0, rtol=1e-6)
    gray = np.array([[0, 255], [51, 102]], np.uint8)
    for g in (gray, gray[..., None]):
        out = pp.to_float_image(g)
        assert out.shape == (2, 2, 3)
        np.testing.assert_allclose(out, np.repeat(gray[..., None] / 255.0, 3, -1), rtol=1e-6)
    rgba = np.concatenate([rgb, np.full((2, 3, 1), 9, np.uint8)], -1)
    np.testing.assert_allclose(pp.to_float_image(rgba), rgb / 255.0, rtol=1e-6)
    with pytest.raises(ValueError, match=r"\(2, 3, 2\)"):
        pp.to_float_image(np.zeros((2, 3, 2), np.uint8))
    with pytest.raises(ValueError, match="int32"):
        pp.to_float_image(np.zeros((2, 3, 3), np.int32))
