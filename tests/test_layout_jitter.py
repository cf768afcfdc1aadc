"""layout_jitter against shifted NumPy arrays, hand-derived bilinear values and its bounds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mvkp_jax import layout_jitter as lj

GROUPS = ((0, 1, 2), (3, 4))     # keypoint 5 is in no group
N, VIEWS, SIDE = 6, 2, 8


def _maps(batch=2, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((batch, SIDE, SIDE, VIEWS * N)).astype(np.float32)


def _shifted(image, dx, dy):
    """image moved by whole cells (dx right, dy down), zero fill: the NumPy reference."""
    out = np.zeros_like(image)
    h, w = image.shape
    out[max(dy, 0):h + min(dy, 0), max(dx, 0):w + min(dx, 0)] = \
        image[max(-dy, 0):h + min(-dy, 0), max(-dx, 0):w + min(-dx, 0)]
    return out


def test_whole_cell_offsets_match_numpy_shifts_in_every_view():
    maps = _maps()
    cells = np.random.default_rng(1).integers(-3, 4, (2, N, 2))
    out = np.asarray(lj.translate_maps(jnp.asarray(maps), jnp.asarray(cells / SIDE,
                                                                       jnp.float32),
                                       num_views=VIEWS))
    for b in range(2):
        for view in range(VIEWS):
            for k in range(N):
                c = view * N + k
                np.testing.assert_allclose(out[b, :, :, c], _shifted(maps[b, :, :, c],
                                                                     *cells[b, k]), atol=1e-6)


def test_half_cell_offset_is_the_mean_of_two_neighbours():
    maps = _maps(batch=1)
    offsets = np.zeros((1, N, 2), np.float32)
    offsets[0, 2] = (0.5 / SIDE, 0.0)         # keypoint 2 half a cell to the right
    out = np.asarray(lj.translate_maps(jnp.asarray(maps), jnp.asarray(offsets),
                                       num_views=VIEWS))
    for c in (2, N + 2):
        src = maps[0, :, :, c]
        np.testing.assert_allclose(out[0, :, 1:, c], (src[:, :-1] + src[:, 1:]) / 2,
                                   atol=1e-6)
        np.testing.assert_allclose(out[0, :, 0, c], src[:, 0] / 2, atol=1e-6)   # zero fill
    untouched = [c for c in range(VIEWS * N) if c % N != 2]
    np.testing.assert_array_equal(out[0][..., untouched], maps[0][..., untouched])


def test_offsets_share_the_part_draw_within_a_group_and_stay_in_bounds():
    offsets = np.asarray(lj.draw_offsets(jax.random.key(0), 4000, GROUPS, N, part_shift=0.2,
                                         keypoint_shift=0.0))
    np.testing.assert_array_equal(offsets[:, 1], offsets[:, 0])
    np.testing.assert_array_equal(offsets[:, 4], offsets[:, 3])
    np.testing.assert_array_equal(offsets[:, 5], 0.0)
    assert np.abs(offsets).max() <= 0.2 and np.abs(offsets).max() > 0.19
    assert abs(np.corrcoef(offsets[:, 0, 0], offsets[:, 3, 0])[0, 1]) < 0.1   # independent
    both = np.asarray(lj.draw_offsets(jax.random.key(1), 4000, GROUPS, N, part_shift=0.2,
                                      keypoint_shift=0.05))
    spread = np.abs(both[:, 0] - both[:, 1])          # same part, own draws
    assert spread.max() <= 0.1 + 1e-6 and spread.max() > 0.09
    assert np.abs(both[:, 5]).max() <= 0.05 + 1e-6
    # Uniform per axis: variance (2a)^2 / 12 for a = 0.2 (+ 0.05 for the keypoint's own).
    np.testing.assert_allclose(both[:, 0].var(axis=0), (0.4 ** 2 + 0.1 ** 2) / 12, rtol=0.1)


def test_no_shift_is_the_identity_and_keeps_dtype():
    maps = jnp.asarray(_maps(), jnp.bfloat16)
    out = lj.jitter_layout(jax.random.key(0), maps, GROUPS, num_views=VIEWS, part_shift=0.0,
                           keypoint_shift=0.0)
    assert out is maps
    moved = lj.jitter_layout(jax.random.key(0), maps, GROUPS, num_views=VIEWS,
                             part_shift=0.1, keypoint_shift=0.0)
    assert moved.dtype == jnp.bfloat16 and moved.shape == maps.shape


def test_jitter_is_translate_maps_of_the_drawn_offsets():
    maps = jnp.asarray(_maps())
    key = jax.random.key(3)
    got = lj.jitter_layout(key, maps, GROUPS, num_views=VIEWS, part_shift=0.1,
                           keypoint_shift=0.05)
    offsets = lj.draw_offsets(key, 2, GROUPS, N, part_shift=0.1, keypoint_shift=0.05)
    np.testing.assert_array_equal(got, lj.translate_maps(maps, offsets, num_views=VIEWS))
    # Moving mass only: each map's sum does not grow (zero fill can only lose it).
    assert np.all(np.asarray(got).sum((1, 2)) <= np.asarray(maps).sum((1, 2)) + 1e-4)


@pytest.mark.parametrize("kwargs, match", [
    ({"part_shift": 0.6}, r"part_shift must be in \[0, 0.5\]"),
    ({"keypoint_shift": float("nan")}, r"keypoint_shift must be in \[0, 0.5\]"),
    ({"groups": ((0, 6),)}, r"keypoint indices in \[0, 6\)"),
    ({"groups": ((0, 6),), "part_shift": 0.0}, r"keypoint indices in \[0, 6\)"),
    ({"num_views": 5}, "not num_views=5 blocks"),
])
def test_jitter_layout_refuses(kwargs, match):
    args = {"groups": GROUPS, "num_views": VIEWS, "part_shift": 0.1, "keypoint_shift": 0.0,
            **kwargs}
    groups = args.pop("groups")
    with pytest.raises(ValueError, match=match):
        lj.jitter_layout(jax.random.key(0), jnp.asarray(_maps()), groups, **args)


def test_translate_maps_refuses_offsets_and_maps_of_the_wrong_shape():
    with pytest.raises(ValueError, match=r"offsets must be \(B, N, 2\)"):
        lj.translate_maps(jnp.asarray(_maps()), jnp.zeros((2, N + 1, 2)), num_views=VIEWS)
    with pytest.raises(ValueError, match="not num_views=5 blocks"):
        lj.translate_maps(jnp.asarray(_maps()), jnp.zeros((2, 2, 2)), num_views=5)
