"""Losses against independent NumPy references, plus registry-wide properties."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage, special

from mvkp_jax import losses
from mvkp_jax.geometry import make_pose_bins
from mvkp_jax.losses import contrastive as C

STRIDE = 4.0


# ----------------------------------------------------------------- NumPy references
def np_sample(desc: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear, edge-replicated, re-normalised sample of desc (h, w, d) at pixels xy (P, 2)."""
    uv = (xy - 0.5) / STRIDE
    coords = np.stack([uv[:, 1], uv[:, 0]])
    f = np.stack([ndimage.map_coordinates(desc[..., c], coords, order=1, mode="nearest")
                  for c in range(desc.shape[-1])], axis=-1)
    return f / np.linalg.norm(f, axis=-1, keepdims=True)


def np_contrastive(desc1, desc2, p1, p2, valid, targets, hard, *, margin, form, radius=4.0):
    """Pooled UCN loss given explicit negatives.

    targets[b][i]: index j of the random negative of point i (None: no random negative);
    hard[b][i]: True to try the whole-map nearest descriptor first.
    """
    total, count = 0.0, 0
    for b in range(desc1.shape[0]):
        f1, f2 = np_sample(desc1[b], p1[b]), np_sample(desc2[b], p2[b])
        h, w, _ = desc2[b].shape
        for i in np.flatnonzero(valid[b]):
            total += np.sum((f1[i] - f2[i]) ** 2)
            count += 1
            neg = None if targets[b][i] is None else f2[targets[b][i]]
            if hard[b][i]:
                best = min(itertools.product(range(h), range(w)),
                           key=lambda yx: np.sum((desc2[b][yx] - f1[i]) ** 2))
                true = (p2[b, i] - 0.5) / STRIDE
                if np.hypot(best[1] - true[0], best[0] - true[1]) > radius:
                    neg = desc2[b][best]
            if neg is None:
                continue
            dist = np.linalg.norm(f1[i] - neg)
            total += max(0.0, margin - dist) ** 2 if form == "code" else max(0.0, margin - dist**2)
            count += 1
    return total / (2 * count)


def _cells_far(p2, h, w, radius):
    true = (p2 - 0.5) / STRIDE
    ys, xs = np.mgrid[0:h, 0:w]
    return np.hypot(xs.ravel() - true[0], ys.ravel() - true[1]) > radius


def np_triplet(desc1, desc2, p1, p2, valid, margin, radius=4.0):
    vals = []
    for b in range(desc1.shape[0]):
        f1, f2 = np_sample(desc1[b], p1[b]), np_sample(desc2[b], p2[b])
        flat = desc2[b].reshape(-1, desc2.shape[-1])
        for i in np.flatnonzero(valid[b]):
            far = _cells_far(p2[b, i], *desc2.shape[1:3], radius)
            d_all = np.linalg.norm(flat - f1[i], axis=-1)
            d_neg = d_all[far].min()
            vals.append(max(0.0, margin + np.linalg.norm(f1[i] - f2[i]) - d_neg))
    return np.mean(vals)


def np_infonce(desc1, desc2, p1, p2, valid, temperature, radius):
    vals = []
    for b in range(desc1.shape[0]):
        f1, f2 = np_sample(desc1[b], p1[b]), np_sample(desc2[b], p2[b])
        flat = desc2[b].reshape(-1, desc2.shape[-1])
        for i in np.flatnonzero(valid[b]):
            far = _cells_far(p2[b, i], *desc2.shape[1:3], radius)
            logits = np.concatenate([[f1[i] @ f2[i]], flat[far] @ f1[i]]) / temperature
            vals.append(-special.log_softmax(logits)[0])
    return np.mean(vals)


def _random_case(seed, b=2, h=5, w=6, d=5, p=4):
    rng = np.random.default_rng(seed)
    desc1 = rng.normal(size=(b, h, w, d)).astype(np.float32) * 0.5
    desc2 = rng.normal(size=(b, h, w, d)).astype(np.float32) * 0.5
    size = np.array([w, h]) * STRIDE
    p1 = (rng.uniform(size=(b, p, 2)) * size).astype(np.float32)
    p2 = (rng.uniform(size=(b, p, 2)) * size).astype(np.float32)
    return desc1, desc2, p1, p2


# ----------------------------------------------------------------- sampling, derangement
def test_bilinear_sampling_matches_scipy():
    desc1, _, p1, _ = _random_case(0)
    p1[0, 0] = [-3.0, 100.0]  # outside the map: edge replicated
    got = C.sample_points(jnp.asarray(desc1), jnp.asarray(p1), STRIDE)
    for b in range(2):
        np.testing.assert_allclose(got[b], np_sample(desc1[b], p1[b]), rtol=1e-5, atol=1e-6)


def test_derangement_never_fixes_a_point_and_only_targets_valid_points():
    rng = np.random.default_rng(1)
    valid = jnp.asarray(rng.uniform(size=(64, 9)) < 0.6)
    for seed in range(4):
        order = C.random_order(jax.random.key(seed), valid)
        for shift in (1, 2):
            target, usable = (np.asarray(a) for a in C.derangement(order, valid, shift))
            for row_valid, row_t, row_u in zip(np.asarray(valid), target, usable):
                idx = np.flatnonzero(row_valid)
                if len(idx) <= shift and len(idx) > 0 and shift % len(idx) == 0:
                    assert not row_u.any()
                    continue
                assert np.array_equal(row_u, row_valid)
                assert np.all(row_t[idx] != idx)
                assert np.all(row_valid[row_t[idx]])
                assert sorted(row_t[idx]) == list(idx)  # a bijection of the valid points


def test_derangement_is_random_across_keys():
    valid = jnp.ones((1, 6), bool)
    seen = {tuple(np.asarray(C.derangement(C.random_order(jax.random.key(s), valid), valid)[0])[0])
            for s in range(30)}
    assert len(seen) > 5


# ----------------------------------------------------------------- contrastive values
@pytest.mark.parametrize("form,fn", [("code", losses.contrastive_loss),
                                     ("paper", losses.contrastive_paper_loss)])
def test_contrastive_random_negatives_match_numpy(form, fn):
    # Two valid points per row: the only derangement is the swap, so negatives are fixed.
    desc1, desc2, p1, p2 = _random_case(2)
    valid = np.array([[True, False, True, False], [False, True, True, False]])
    targets = [{0: 2, 2: 0}, {1: 2, 2: 1}]
    hard = [[False] * 4] * 2
    want = np_contrastive(desc1, desc2, p1, p2, valid, targets, hard, margin=1.5, form=form)
    got, aux = jax.jit(lambda *a: fn(*a, stride=STRIDE, margin=1.5, hard_fraction=0.0))(
        desc1, desc2, p1, p2, valid, jax.random.key(3))
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert aux["num_pos"] == 4 and aux["num_neg"] == 4 and aux["hard_fraction"] == 0


def test_contrastive_three_points_matches_one_of_the_two_cycles():
    desc1, desc2, p1, p2 = _random_case(4, b=1, p=3)
    valid = np.ones((1, 3), bool)
    cycles = [{0: 1, 1: 2, 2: 0}, {0: 2, 1: 0, 2: 1}]
    refs = [np_contrastive(desc1, desc2, p1, p2, valid, [c], [[False] * 3], margin=1.0,
                           form="code") for c in cycles]
    fn = jax.jit(lambda key: losses.contrastive_loss(desc1, desc2, p1, p2, valid, key,
                                                     stride=STRIDE, hard_fraction=0.0)[0])
    got = np.array([float(fn(jax.random.key(s))) for s in range(12)])
    match = np.abs(got[:, None] - np.array(refs)[None, :]) < 1e-5
    assert match.any(1).all() and match.any(0).all()  # each value is a cycle; both occur


def _hard_negative_case():
    """Unit one-hot descriptors on a 1 x 12 map; points on cell centres (x = 4 j + 0.5).

    Point 0 matches cell 1; the descriptor nearest to it sits at cell 9 (8 cells away): hard.
    Point 1 matches cell 6; the nearest one sits at cell 4 (2 cells away): random fallback.
    """
    d = 4
    desc1 = np.zeros((1, 1, 12, d), np.float32)
    desc2 = np.zeros((1, 1, 12, d), np.float32)
    desc1[0, 0, 1] = [1, 0, 0, 0]
    desc1[0, 0, 6] = [0, 1, 0, 0]
    desc2[0, 0, :] = [0, 0, 0, 1]
    desc2[0, 0, 1] = [0.6, 0.8, 0, 0]   # true match of point 0, not its nearest
    desc2[0, 0, 9] = [0.9, 0, 0.1, 0]   # nearest to point 0, far from cell 1
    desc2[0, 0, 6] = [0.8, 0.6, 0, 0]   # true match of point 1
    desc2[0, 0, 4] = [0, 0.95, 0.05, 0]  # nearest to point 1, within 4 cells of cell 6
    centre = lambda j: [STRIDE * j + 0.5, 0.5]  # noqa: E731
    p1 = np.array([[centre(1), centre(6)]], np.float32)
    return desc1, desc2, p1, p1.copy(), np.ones((1, 2), bool)


def test_nearest_cells_exact_on_constructed_map():
    desc1, desc2, p1, _, _ = _hard_negative_case()
    f1 = C.sample_points(jnp.asarray(desc1), jnp.asarray(p1), STRIDE)
    np.testing.assert_array_equal(C.nearest_cells(f1, jnp.asarray(desc2)), [[9, 4]])


@pytest.mark.parametrize("form,fn", [("code", losses.contrastive_loss),
                                     ("paper", losses.contrastive_paper_loss)])
def test_hard_negatives_used_only_beyond_radius(form, fn):
    desc1, desc2, p1, p2, valid = _hard_negative_case()
    want = np_contrastive(desc1, desc2, p1, p2, valid, [{0: 1, 1: 0}], [[True, True]],
                          margin=1.0, form=form)
    got, aux = fn(desc1, desc2, p1, p2, valid, jax.random.key(0), stride=STRIDE,
                  hard_fraction=1.0, hard_min_cells=4.0)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert float(aux["hard_fraction"]) == 0.5  # point 0 only
    # With a radius of 10 cells no candidate qualifies: all negatives are random.
    want_none = np_contrastive(desc1, desc2, p1, p2, valid, [{0: 1, 1: 0}], [[False] * 2],
                               margin=1.0, form=form)
    got_none, aux = fn(desc1, desc2, p1, p2, valid, jax.random.key(0), stride=STRIDE,
                       hard_fraction=1.0, hard_min_cells=10.0)
    np.testing.assert_allclose(got_none, want_none, rtol=1e-6)
    assert float(aux["hard_fraction"]) == 0.0


def _widened(desc: np.ndarray, width: int) -> np.ndarray:
    """The 1 x 12 case map padded on the right to 1 x ``width`` with the background value."""
    out = np.zeros((1, 1, width, desc.shape[-1]), np.float32)
    out[..., -1] = 1.0
    out[:, :, :desc.shape[2]] = desc
    return out


@pytest.mark.parametrize("width,radius,hard_points", [
    (12, 12 * 4 / 56, {0, 1}),   # radius 0.86 cells: point 1's nearest, 2 cells off, is hard
    (56, 4.0, {0}),              # the authors' map: radius 4 cells, point 1 falls back
    (112, 8.0, set()),           # radius 8 cells: point 0's nearest, 8 cells off, is not
])
def test_hard_radius_scales_with_the_map(width, radius, hard_points):
    """Default radius = 4/56 of the map's longer side, checked in cells at three map sizes."""
    desc1, desc2, p1, p2, valid = _hard_negative_case()
    desc1, desc2 = _widened(desc1, width), _widened(desc2, width)
    assert C.exclusion_radius(1, width) == pytest.approx(radius)
    want = np_contrastive(desc1, desc2, p1, p2, valid, [{0: 1, 1: 0}],
                          [[0 in hard_points, 1 in hard_points]], margin=1.0, form="code",
                          radius=radius)
    got, aux = losses.contrastive_loss(desc1, desc2, p1, p2, valid, jax.random.key(0),
                                       stride=STRIDE)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert float(aux["hard_fraction"]) == len(hard_points) / 2


def test_every_hard_negative_found_replaces_the_random_one_by_default():
    desc1, desc2, p1, p2, valid = _hard_negative_case()
    for seed in range(8):  # no random half: the same two points are hard for every key
        _, aux = losses.contrastive_loss(desc1, desc2, p1, p2, valid, jax.random.key(seed),
                                         stride=STRIDE)
        assert float(aux["hard_fraction"]) == 1.0


def test_random_negative_never_coincides_with_the_true_match():
    """Points 0 and 1 share a location in image 2 (a shared skeleton endpoint): pairing them
    as a random negative would push a match away from itself, so that pair is dropped."""
    desc1, desc2, p1, p2 = _random_case(11, b=1, p=3)
    p2[0, 1] = p2[0, 0]
    p2[0, 2] = p2[0, 0] + [40.0, 0.0]  # far from both
    valid = np.ones((1, 3), bool)
    counts = set()
    for seed in range(6):
        _, aux = losses.contrastive_loss(desc1, desc2, p1, p2, valid, jax.random.key(seed),
                                         stride=STRIDE, hard_fraction=0.0)
        counts.add(float(aux["num_neg"]))
        # the old rule (random_min_cells=0) keeps all three random negatives
        _, old = losses.contrastive_loss(desc1, desc2, p1, p2, valid, jax.random.key(seed),
                                         stride=STRIDE, hard_fraction=0.0,
                                         random_min_cells=0.0)
        assert float(old["num_neg"]) == 3
    # a 3-cycle always pairs 0 and 1 once (one direction): exactly that negative goes
    assert counts == {2.0}


def test_hard_fraction_picks_that_share_of_points():
    desc1, desc2, p1, p2, valid = _hard_negative_case()
    fn = jax.jit(lambda key: losses.contrastive_loss(desc1, desc2, p1, p2, valid, key,
                                                     stride=STRIDE, hard_fraction=0.5,
                                                     hard_min_cells=4.0)[1])
    fractions = {float(fn(jax.random.key(s))["hard_fraction"]) for s in range(16)}
    # floor(0.5 * 2) = 1 candidate: point 0 (hard) or point 1 (falls back), both occur.
    assert fractions == {0.0, 0.5}


def test_several_negatives_per_positive():
    desc1, desc2, p1, p2 = _random_case(5, b=1, p=3)
    valid = np.ones((1, 3), bool)
    # Shifts 1 and 2 of a 3-cycle: every other point is a negative of every point.
    want_total = []
    f1, f2 = np_sample(desc1[0], p1[0]), np_sample(desc2[0], p2[0])
    for i in range(3):
        want_total.append(np.sum((f1[i] - f2[i]) ** 2))
        for j in range(3):
            if j != i:
                want_total.append(max(0.0, 1.0 - np.linalg.norm(f1[i] - f2[j])) ** 2)
    got, aux = losses.contrastive_loss(desc1, desc2, p1, p2, valid, jax.random.key(1),
                                       stride=STRIDE, num_negatives=2, hard_fraction=0.0)
    np.testing.assert_allclose(got, np.sum(want_total) / (2 * 9), rtol=1e-5)
    assert aux["num_neg"] == 6


def test_triplet_and_infonce_match_numpy():
    desc1, desc2, p1, p2 = _random_case(6, h=6, w=7)
    valid = np.array([[True, True, False, True], [True, False, True, True]])
    got, _ = losses.triplet_hardest_loss(desc1, desc2, p1, p2, valid, stride=STRIDE,
                                         margin=0.7, hard_min_cells=2.0)
    np.testing.assert_allclose(got, np_triplet(desc1, desc2, p1, p2, valid, 0.7, 2.0),
                               rtol=1e-5)
    got, _ = losses.infonce_loss(desc1, desc2, p1, p2, valid, stride=STRIDE,
                                 temperature=0.3, exclude_cells=1.5)
    np.testing.assert_allclose(got, np_infonce(desc1, desc2, p1, p2, valid, 0.3, 1.5),
                               rtol=1e-5)


# ----------------------------------------------------------------- every registered loss
@pytest.mark.parametrize("name", sorted(losses.LOSSES))
def test_registered_loss_is_scalar_finite_and_differentiable(name):
    desc1, desc2, p1, p2 = _random_case(7, h=6, w=6, d=4, p=6)
    valid = np.random.default_rng(0).uniform(size=(2, 6)) < 0.7
    fn = losses.get_loss(name, stride=STRIDE)

    def scalar(d1, d2, mask):
        return fn(d1, d2, p1, p2, mask, jax.random.key(0))

    step = jax.jit(jax.value_and_grad(scalar, argnums=(0, 1), has_aux=True))
    (loss, aux), grads = step(jnp.asarray(desc1), jnp.asarray(desc2), valid)
    assert loss.shape == () and np.isfinite(loss)
    assert all(np.shape(v) == () and np.isfinite(v) for v in aux.values())
    for g in grads:
        assert np.all(np.isfinite(g)) and np.any(g != 0)
    # No valid pair at all: finite zero loss, not NaN.
    (empty, _), grads = step(jnp.asarray(desc1), jnp.asarray(desc2), np.zeros((2, 6), bool))
    assert float(empty) == 0.0 and all(np.all(np.isfinite(g)) for g in grads)


def test_get_loss_binds_hypers_and_rejects_bad_names():
    desc1, desc2, p1, p2 = _random_case(8)
    valid = np.ones((2, 4), bool)
    bound = losses.get_loss("infonce", stride=STRIDE, temperature=0.2)
    direct = losses.infonce_loss(desc1, desc2, p1, p2, valid, None, stride=STRIDE,
                                 temperature=0.2)
    np.testing.assert_allclose(bound(desc1, desc2, p1, p2, valid, None)[0], direct[0])
    with pytest.raises(ValueError, match="contrastive_paper"):
        losses.get_loss("nope")
    with pytest.raises(ValueError, match="temperature"):
        losses.get_loss("contrastive", temperature=0.1)


def test_bad_shapes_name_the_argument():
    desc1, desc2, p1, p2 = _random_case(9)
    with pytest.raises(ValueError, match="valid"):
        losses.contrastive_loss(desc1, desc2, p1, p2, np.ones((2, 3), bool),
                                jax.random.key(0), stride=STRIDE)
    with pytest.raises(ValueError, match="desc2"):
        losses.infonce_loss(desc1, desc2[..., :2], p1, p2, np.ones((2, 4), bool),
                            stride=STRIDE)


# ----------------------------------------------------------------- pose losses
def np_pose_loss(logits, angles, bins, kernels, weights):
    total, per_head = 0.0, []
    for h, (name, b) in enumerate(zip(("azimuth", "elevation", "tilt"), bins)):
        log_p = special.log_softmax(np.asarray(logits[name], np.float64), axis=-1)
        gt = b.encode(angles[:, h])
        bw, sigma, scale = kernels[h]
        vals = []
        for row, g in zip(log_p, gt):
            s = 0.0
            for k in range(-bw, bw + 1):
                j = g + k
                if b.circular:
                    j %= b.num_bins
                elif not 0 <= j < b.num_bins:
                    continue
                s -= scale * np.exp(-abs(k) / sigma) * row[j]
            vals.append(s)
        per_head.append(np.mean(vals))
        total += weights[h] * per_head[-1]
    return total, per_head


KERNELS = {
    "render_for_cnn": [(15, 5.0, 1.0), (5, 3.0, 1.0), (5, 3.0, 1.0)],
    "authors": [(2, 3.0, 0.2)] * 3,
    "cross_entropy": [(0, 1.0, 1.0)] * 3,
}


@pytest.mark.parametrize("counts", [(360, 90, 50), (360, 360, 360)])
@pytest.mark.parametrize("kind", sorted(losses.POSE_LOSSES))
def test_pose_loss_matches_numpy_with_wraparound(kind, counts):
    bins = make_pose_bins(counts)
    rng = np.random.default_rng(10)
    # Bins 0 and 359 of azimuth, the clipped ends of elevation / tilt, and interior angles.
    angles = np.array([[0.3, -45.0, -25.0], [359.7, 44.9, 24.5], [181.2, 3.3, -7.9],
                       [2.0, 60.0, -170.0]], np.float32)
    logits = {n: rng.normal(size=(4, c)).astype(np.float32) * 2
              for n, c in zip(("azimuth", "elevation", "tilt"), counts)}
    want, heads = np_pose_loss(logits, angles, bins, KERNELS[kind], (1.0, 0.3, 0.7))
    got, aux = jax.jit(lambda lg, a: losses.get_pose_loss(kind, weights=(1.0, 0.3, 0.7))(
        lg, a, bins))(logits, angles)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(aux["loss_elevation"], heads[1], rtol=1e-5)


def test_pose_loss_hand_values_on_uniform_logits():
    bins = make_pose_bins()
    logits = {"azimuth": jnp.zeros((1, 360)), "elevation": jnp.zeros((1, 90)),
              "tilt": jnp.zeros((1, 50))}
    angles = jnp.array([[10.0, 0.0, 0.0]])
    ce, _ = jax.jit(lambda lg: losses.pose_loss(lg, angles, bins, kind="cross_entropy"))(logits)
    np.testing.assert_allclose(ce, np.log(360) + 0.5 * np.log(90) + 0.5 * np.log(50), rtol=1e-6)
    # Authors: interior bins keep all five offsets; the weights sum to 0.2 (1 + 2e^-1/3 + 2e^-2/3).
    au, _ = jax.jit(lambda lg: losses.pose_loss(lg, angles, bins, kind="authors",
                                                weights=(1.0, 0.0, 0.0)))(logits)
    w = 0.2 * (1 + 2 * np.exp(-1 / 3) + 2 * np.exp(-2 / 3))
    np.testing.assert_allclose(au, w * np.log(360), rtol=1e-6)


def test_pose_loss_gradient_finite_and_errors():
    bins = make_pose_bins((12, 6, 4))
    logits = {"azimuth": jnp.ones((2, 12)), "elevation": jnp.ones((2, 6)),
              "tilt": jnp.ones((2, 4))}
    angles = jnp.array([[0.0, 0.0, 0.0], [300.0, 40.0, -20.0]])
    for kind in losses.POSE_LOSSES:
        g = jax.jit(jax.grad(lambda lg: losses.pose_loss(lg, angles, bins, kind=kind)[0]))(
            logits)
        assert all(np.all(np.isfinite(v)) for v in g.values())
    with pytest.raises(ValueError, match="cross_entropy"):
        losses.get_pose_loss("softmax")
    with pytest.raises(ValueError, match="elevation"):
        losses.pose_loss({**logits, "elevation": jnp.ones((2, 7))}, angles, bins,
                         kind="authors")
