"""Tests for mvkp_jax.correspondence against NumPy references and hand-built cases.

Each test seeds its own generator, so its inputs do not depend on test order or ``-k``.
"""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mvkp_jax import correspondence as corr


def unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=-1, keepdims=True)).astype(np.float32)


def random_inputs(b=2, h=6, w=5, d=16, m=3, n=4, seed=0):
    rng = np.random.default_rng(seed)
    return unit(rng.standard_normal((b, h, w, d))), unit(rng.standard_normal((m, n, d)))


def numpy_maps(q, kd, *, variant="softmax", temperature=corr.DEFAULT_TEMPERATURE, mask=None):
    """Independent float64 NumPy mvK with an explicit loop over batch, views, keypoints."""
    b, h, w, _ = q.shape
    m, n, _ = kd.shape
    out = np.zeros((b, h, w, m * n))
    for bi in range(b):
        for v in range(m):
            for k in range(n):
                s = np.maximum(q[bi].astype(np.float64) @ kd[v, k].astype(np.float64), 0.0)
                if variant == "softmax":
                    e = np.exp((s - s.max()) / temperature)
                    c = e / e.sum()
                else:
                    c = 10.0 * s / np.exp(s).sum()
                if mask is not None and not mask[v, k]:
                    c = np.zeros_like(c)
                out[bi, :, :, v * n + k] = c
    return out


def numpy_bilinear(desc_map, xy, stride):
    h, w, _ = desc_map.shape
    out = []
    for x, y in xy:
        u = min(max((x - 0.5) / stride, 0.0), w - 1.0)
        v = min(max((y - 0.5) / stride, 0.0), h - 1.0)
        j0, i0 = int(np.floor(u)), int(np.floor(v))
        j1, i1 = min(j0 + 1, w - 1), min(i0 + 1, h - 1)
        a, c = u - j0, v - i0
        val = ((1 - a) * (1 - c) * desc_map[i0, j0] + a * (1 - c) * desc_map[i0, j1]
               + (1 - a) * c * desc_map[i1, j0] + a * c * desc_map[i1, j1])
        out.append(val / np.linalg.norm(val))
    return np.array(out)


# --------------------------------------------------------------------------- sampling


def test_bilinear_matches_numpy_on_random_points():
    rng = np.random.default_rng(10)
    dmap = unit(rng.standard_normal((7, 9, 8)))
    xy = rng.uniform(-3, 40, size=(25, 2)).astype(np.float32)   # includes out-of-grid points
    got = jax.jit(corr.sample_descriptors, static_argnums=2)(dmap, xy, 4)
    np.testing.assert_allclose(got, numpy_bilinear(dmap, xy, 4), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-6)


def test_bilinear_at_cell_centres_is_exact():
    rng = np.random.default_rng(11)
    dmap = unit(rng.standard_normal((5, 6, 8)))
    i, j = np.meshgrid(np.arange(5), np.arange(6), indexing="ij")
    # Cell (i, j) of a stride-4 map is centred at pixel coordinates (4 j + 0.5, 4 i + 0.5).
    xy = np.stack([4 * j.ravel() + 0.5, 4 * i.ravel() + 0.5], -1)
    got = corr.sample_descriptors(dmap, xy, 4)
    np.testing.assert_allclose(got, dmap.reshape(-1, 8), atol=1e-6)
    # Half way between two horizontal neighbours: their normalised mean.
    mid = corr.sample_descriptors(dmap, np.array([[4 * 1.5 + 0.5, 0.5]]), 4)[0]
    np.testing.assert_allclose(mid, unit(dmap[0, 1] + dmap[0, 2]), atol=1e-6)


def test_nearest_uses_containing_cell():
    rng = np.random.default_rng(12)
    dmap = unit(rng.standard_normal((4, 4, 8)))
    xy = np.array([[0.2, 0.2], [7.9, 4.0], [8.0, 15.99], [100.0, -5.0]], np.float32)
    got = corr.sample_descriptors(dmap, xy, 4, mode="nearest")
    expect = dmap[[0, 1, 3, 0], [0, 1, 2, 3]]
    np.testing.assert_allclose(got, expect, atol=1e-6)


def test_template_descriptors_vmap_equals_loop():
    rng = np.random.default_rng(13)
    maps = unit(rng.standard_normal((3, 6, 6, 8)))
    kps = rng.uniform(0, 24, size=(3, 5, 2)).astype(np.float32)
    got = corr.template_keypoint_descriptors(maps, kps, 4)
    assert got.shape == (3, 5, 8)
    for v in range(3):
        np.testing.assert_allclose(got[v], numpy_bilinear(maps[v], kps[v], 4), atol=1e-5)


# --------------------------------------------------------------------------- maps


# T = 0.1 takes the fast path's constant softmax shift, T = 0.01 (< 1/64) its max shift.
@pytest.mark.parametrize("variant,temperature", [("softmax", 0.1), ("softmax", 0.01),
                                                 ("authors", 0.1)])
def test_fast_equals_reference_loop_and_numpy(variant, temperature):
    rng = np.random.default_rng(14)
    q, kd = random_inputs()
    mask = rng.random((3, 4)) > 0.3
    fast = jax.jit(corr.correspondence_maps, static_argnames=("variant", "temperature"))
    ref = jax.jit(corr.correspondence_maps_reference,
                  static_argnames=("variant", "temperature"))
    got = fast(q, kd, variant=variant, temperature=temperature, keypoint_mask=mask)
    want = ref(q, kd, variant=variant, temperature=temperature, keypoint_mask=mask)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # Elsewhere the dot is lowered differently; its float32 rounding (~1e-8) is amplified by
    # 1 / T in the logits.
    tol = 1e-6 * max(1.0, 0.1 / temperature)
    np.testing.assert_allclose(got, numpy_maps(q, kd, variant=variant, temperature=temperature,
                                               mask=mask), atol=tol)
    # The vmap reference equals a Python loop over batch and views of the single-pair
    # function, channel view * N + k.
    for b in range(q.shape[0]):
        for v in range(kd.shape[0]):
            pair = corr.pair_correspondence(q[b], kd[v], variant=variant,
                                            temperature=temperature)
            pair = np.where(mask[v], pair, 0.0)
            np.testing.assert_allclose(want[b, :, :, v * 4:(v + 1) * 4], pair, atol=tol)


def test_softmax_maps_sum_to_one_and_masked_are_zero():
    q, kd = random_inputs()
    mask = np.ones((3, 4), bool)
    mask[1, 2] = mask[2, 0] = False
    maps = np.asarray(corr.correspondence_maps(q, kd, keypoint_mask=mask))
    sums = maps.sum(axis=(1, 2)).reshape(2, 3, 4)
    np.testing.assert_allclose(sums[:, mask], 1.0, atol=1e-5)
    assert np.all(maps[..., 1 * 4 + 2] == 0) and np.all(maps[..., 2 * 4 + 0] == 0)


def test_true_match_peaks_at_known_cell():
    q, kd = random_inputs(b=2, h=8, w=8, d=32, m=3, n=4, seed=1)
    cells = [(1, 6), (5, 2), (7, 7), (0, 3)]
    for b in range(2):
        for v in range(3):
            for k, (i, j) in enumerate(cells):
                q[b, (i + v + b) % 8, j] = kd[v, k]
    maps = np.asarray(corr.correspondence_maps(q, kd))
    for b in range(2):
        for v in range(3):
            for k, (i, j) in enumerate(cells):
                c = maps[b, :, :, v * 4 + k]
                assert np.unravel_index(c.argmax(), c.shape) == ((i + v + b) % 8, j)
                assert c.max() > 0.5   # default temperature concentrates a perfect match


def test_resize_variant_matches_downsampled_numpy():
    q, kd = random_inputs(b=1, h=8, w=8, d=16)
    got = corr.correspondence_maps(q, kd, variant="authors", resize_to=4)
    assert got.shape == (1, 4, 4, 12)
    # Half-pixel bilinear 8 -> 4 without antialiasing averages each 2x2 block.
    small = q.reshape(1, 4, 2, 4, 2, 16).mean(axis=(2, 4))
    np.testing.assert_allclose(got, numpy_maps(small, kd, variant="authors"), atol=1e-6)


@pytest.mark.parametrize("temperature", [1e-4, 1e-2, 1.0, 1e4])
def test_extreme_temperatures_finite(temperature):
    q, kd = random_inputs()
    maps = np.asarray(corr.correspondence_maps(q, kd, temperature=temperature))
    assert np.all(np.isfinite(maps))
    np.testing.assert_allclose(maps.sum(axis=(1, 2)), 1.0, atol=1e-5)
    if temperature == 1e4:   # nearly uniform over the 30 cells
        np.testing.assert_allclose(maps, 1.0 / 30, rtol=1e-3)


def test_gradients_finite():
    q, kd = random_inputs()
    mask = np.ones((3, 4), bool)
    mask[0, 0] = False

    def loss(q, kd):
        maps = corr.correspondence_maps(q, kd, keypoint_mask=mask, temperature=1e-3)
        return jnp.sum(maps * jnp.arange(maps.shape[-1]))

    gq, gk = jax.grad(loss, argnums=(0, 1))(q, kd)
    assert np.all(np.isfinite(gq)) and np.all(np.isfinite(gk))
    assert np.abs(gk).sum() > 0
    np.testing.assert_array_equal(gk[0, 0], 0.0)    # masked keypoint gets no gradient


def test_no_retrace_for_same_shapes():
    q, kd = random_inputs()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def fn(q, kd):
        return corr.correspondence_maps(q, kd)

    for seed in range(3):
        q2, kd2 = random_inputs(seed=seed)
        fn(q2, kd2).block_until_ready()


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("q_shape,kd_shape,mask_shape,match", [
    ((6, 5, 16), (3, 4, 16), None, r"query_maps must have shape \(B, h, w, d\)"),
    ((2, 6, 5, 16), (4, 16), None, r"keypoint_desc must have shape \(m, N, d\)"),
    ((2, 6, 5, 16), (3, 4, 8), None, r"d=16 but keypoint_desc has d=8"),
    ((2, 16, 6, 6), (3, 4, 16), None, r"looks like NCHW"),
    ((2, 6, 5, 3), (3, 4, 3), None, r"looks like an RGB image"),
    ((2, 6, 5, 16), (3, 4, 16), (4, 3), r"keypoint_mask must have shape \(m, N\)"),
])
def test_shape_errors_are_informative(q_shape, kd_shape, mask_shape, match):
    mask = None if mask_shape is None else np.ones(mask_shape, bool)
    with pytest.raises(ValueError, match=match):
        jax.jit(corr.correspondence_maps)(np.zeros(q_shape, np.float32),
                                          np.zeros(kd_shape, np.float32), keypoint_mask=mask)


def test_other_argument_errors():
    q, kd = random_inputs()
    with pytest.raises(ValueError, match="variant must be one of"):
        corr.correspondence_maps(q, kd, variant="cosine")
    with pytest.raises(ValueError, match="temperature must be > 0"):
        corr.correspondence_maps(q, kd, temperature=0.0)
    with pytest.raises(ValueError, match="keypoints_xy must have shape"):
        corr.sample_descriptors(q[0], np.zeros((4, 3)), 4)
    with pytest.raises(ValueError, match=r"template_keypoints must have shape \(m=3"):
        corr.template_keypoint_descriptors(q[:1].repeat(3, 0), np.zeros((2, 4, 2)), 4)


def test_check_finite_names_argument():
    corr.check_finite("query_maps", np.ones((2, 2)))
    bad = np.ones((2, 3))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="query_maps contains 1 NaN"):
        corr.check_finite("query_maps", bad)


def test_grid_round_trip_and_zero_descriptor_gradient():
    rng = np.random.default_rng(15)
    xy = rng.uniform(0, 64, size=(10, 2)).astype(np.float32)
    np.testing.assert_allclose(corr.grid_to_keypoints(corr.keypoints_to_grid(xy, 4), 4), xy,
                               atol=1e-5)
    # Cell 0 is centred on pixel index 0, i.e. coordinate 0.5 (the encoder's receptive field).
    np.testing.assert_allclose(corr.keypoints_to_grid(np.array([[0.5, 4.5]]), 4), [[0.0, 1.0]])
    # An all-zero cell (e.g. zero padding) must not poison training with a NaN gradient.
    dmap = jnp.zeros((3, 3, 4))
    grad = jax.grad(lambda m: corr.sample_descriptors(m, np.array([[4.5, 4.5]]), 4).sum())(dmap)
    assert np.all(np.isfinite(grad))


# --------------------------------------------------------------------------- part dropout

GROUPS = ((0, 1), (2,), (4, 3))  # keypoint 5 in no group: never dropped


def test_drop_keypoint_groups_zeroes_whole_groups_in_every_view():
    m, n = 3, 6
    maps = np.random.default_rng(0).random((64, 2, 2, m * n)).astype(np.float32) + 0.1
    out = np.asarray(corr.drop_keypoint_groups(jax.random.key(0), jnp.asarray(maps), GROUPS,
                                               num_views=m, prob=0.4))
    per_view = out.reshape(64, 2, 2, m, n)
    original = maps.reshape(64, 2, 2, m, n)
    kept = (per_view == original).all(axis=(1, 2))            # (B, m, N)
    zero = (per_view == 0).all(axis=(1, 2))
    assert (kept | zero).all()                                 # a map is kept or zeroed whole
    assert (kept == kept[:, :1]).all()                         # the same in every view
    for group in GROUPS:                                       # a group goes as one
        assert (kept[:, 0, list(group)] == kept[:, 0, group[:1]]).all()
    assert kept[:, :, 5].all()
    assert 0 < zero[:, 0, [0, 2, 3]].sum() < 3 * 64            # some of each kind


def test_drop_keypoint_groups_rate_and_independence():
    b, p = 20000, 0.3
    maps = jnp.ones((b, 1, 1, 2 * 6))
    out = np.asarray(corr.drop_keypoint_groups(jax.random.key(1), maps, GROUPS, num_views=2,
                                               prob=p))
    dropped = out[:, 0, 0, [0, 2, 3]] == 0                     # one keypoint per group
    sigma = np.sqrt(p * (1 - p) / b)
    np.testing.assert_allclose(dropped.mean(axis=0), p, atol=5 * sigma)
    both = (dropped[:, 0] & dropped[:, 1]).mean()              # independent groups
    assert abs(both - p * p) < 5 * np.sqrt(p * p * (1 - p * p) / b)


def test_drop_keypoint_groups_at_zero_is_the_identity_and_keeps_dtype():
    maps = jnp.asarray(np.random.default_rng(2).random((4, 3, 3, 12)), jnp.float16)
    out = corr.drop_keypoint_groups(jax.random.key(0), maps, GROUPS, num_views=2, prob=0.0)
    assert out.dtype == jnp.float16
    np.testing.assert_array_equal(np.asarray(out), np.asarray(maps))


@pytest.mark.parametrize("kwargs, match", [
    ({"prob": 1.0}, r"prob must be in \[0, 1\)"),
    ({"prob": -0.1}, r"prob must be in \[0, 1\)"),
    ({"num_views": 5}, "not num_views=5 blocks"),
    ({"groups": ((0, 6),)}, r"keypoint indices in \[0, 6\)"),
    ({"groups": ((),)}, "non-empty"),
    ({"groups": ()}, "non-empty"),
])
def test_drop_keypoint_groups_refuses(kwargs, match):
    args = {"groups": GROUPS, "num_views": 2, "prob": 0.2, **kwargs}
    with pytest.raises(ValueError, match=match):
        corr.drop_keypoint_groups(jax.random.key(0), jnp.ones((1, 2, 2, 12)), **args)


def test_similarity_maps_match_numpy_and_mask():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(2, 5, 6, 8))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    kd = rng.normal(size=(3, 4, 8))
    kd /= np.linalg.norm(kd, axis=-1, keepdims=True)
    mask = np.ones((3, 4), bool)
    mask[1, 2] = False
    got = np.asarray(corr.similarity_maps(q, kd, mask))
    want = np.maximum(np.einsum("bhwd,vnd->bhwvn", q, kd), 0.0).reshape(2, 5, 6, 12)
    want[..., 1 * 4 + 2] = 0.0
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert got.min() >= 0.0 and got.max() <= 1.0 + 1e-6
    with pytest.raises(ValueError, match="keypoint_mask"):
        corr.similarity_maps(q, kd, mask[:2])


def test_pose_model_feeds_similarities_beside_the_maps():
    """With similarity_channels the pose net reads [softmax maps, similarities]: its first
    layer has 2 m N input channels and its logits change when only the strength changes."""
    from flax import nnx

    from mvkp_jax.models.encoder import EncoderConfig
    from mvkp_jax.models.pose_model import CorrespondencePoseModel, PoseModelConfig

    enc = EncoderConfig(width=0.125, descriptor_dim=8, input_size=32)
    cfg = PoseModelConfig(num_keypoints=4, num_views=2, encoder=enc, bins=(12, 6, 4),
                          pose_width=0.125, similarity_channels=True)
    assert cfg.pose_net_maps == 16
    model = CorrespondencePoseModel(cfg, rngs=nnx.Rngs(0))
    assert model.pose_net.corr[0].b1.conv.kernel.shape[2] == 16
    rng = np.random.default_rng(0)
    q = rng.normal(size=(2, 8, 8, 8)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    kd = rng.normal(size=(2, 4, 8)).astype(np.float32)
    kd /= np.linalg.norm(kd, axis=-1, keepdims=True)
    out = model.pose_logits(jnp.asarray(q), jnp.asarray(kd))
    assert out["azimuth"].shape == (2, 12)
    summary_cfg = PoseModelConfig(num_keypoints=4, num_views=2, encoder=enc, bins=(12, 6, 4),
                                  pose_width=0.125, keypoint_summary=True)
    assert summary_cfg.summary_size == 24
    summary_model = CorrespondencePoseModel(summary_cfg, rngs=nnx.Rngs(0))
    assert summary_model.pose_net.azimuth[0].kernel.shape[0] == (
        model.pose_net.azimuth[0].kernel.shape[0] + 24)
    assert summary_model.pose_logits(jnp.asarray(q), jnp.asarray(kd))["tilt"].shape == (2, 4)
    with pytest.raises(ValueError, match="similarity_channels does not combine"):
        PoseModelConfig(num_keypoints=4, encoder=enc, similarity_channels=True,
                        part_dropout=0.2, part_groups=((0, 1), (2, 3)))


def test_keypoint_summary_by_hand():
    """A map with all its mass on cell (row 1, col 3) of a 3x5 grid sits at x = 0.5, y = 0;
    one split evenly between the corners (0, 0) and (2, 4) at the centre; a masked (zero)
    map at 0, 0 with strength 0."""
    maps = np.zeros((1, 3, 5, 3), np.float32)
    maps[0, 1, 3, 0] = 1.0
    maps[0, 0, 0, 1] = maps[0, 2, 4, 1] = 0.5
    sims = np.zeros_like(maps)
    sims[0, 1, 3, 0], sims[0, 2, 2, 1] = 0.9, 0.4
    got = np.asarray(corr.keypoint_summary(jnp.asarray(maps), jnp.asarray(sims)))
    np.testing.assert_allclose(got, [[0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.9, 0.4, 0.0]], atol=1e-6)
    with pytest.raises(ValueError, match="alike"):
        corr.keypoint_summary(jnp.asarray(maps), jnp.asarray(sims[..., :2]))
