"""Bootstrap intervals against hand-derived cases and large-sample theory."""

import numpy as np
import pytest

from mvkp_jax.bootstrap import metric_intervals, paired_difference


def test_interval_of_a_large_sample_matches_the_asymptotic_width():
    rng = np.random.default_rng(0)
    err = rng.uniform(0.0, 60.0, size=4000)  # median 30, Acc_pi/6 = 0.5
    ci = metric_intervals(err, num_resamples=1000)
    # Asymptotic sd of a sample median: 1 / (2 f(m) sqrt(n)), f = 1/60 for U(0, 60); of a
    # proportion: sqrt(p (1 - p) / n).
    sd_median = 60.0 / (2.0 * np.sqrt(err.size))
    sd_acc = np.sqrt(0.25 / err.size)
    for key, sd in (("med_err", sd_median), ("acc_pi_6", sd_acc)):
        low, high = ci[key]
        assert low < (np.median(err) if key == "med_err" else np.mean(err < 30)) < high
        assert high - low == pytest.approx(2 * 1.96 * sd, rel=0.2), key


def test_paired_difference_of_a_shifted_model_is_exact():
    rng = np.random.default_rng(1)
    a = rng.uniform(0.0, 90.0, size=300)
    d = paired_difference(a + 5.0, a)
    # Every resample shifts the median by exactly 5: a zero-width interval at 5.
    assert d["med_err"]["difference"] == pytest.approx(5.0)
    assert d["med_err"]["low"] == pytest.approx(5.0) and d["med_err"]["high"] == pytest.approx(5.0)
    same = paired_difference(a, a)
    assert same["acc_pi_6"] == {"difference": 0.0, "low": 0.0, "high": 0.0}


def test_paired_interval_is_tighter_than_the_unpaired_one():
    rng = np.random.default_rng(2)
    shared = rng.uniform(0.0, 120.0, size=400)  # image difficulty both models share
    a, b = shared + rng.normal(0, 2, 400).clip(0), shared + rng.normal(0, 2, 400).clip(0)
    paired = paired_difference(a, b)["med_err"]
    ia, ib = metric_intervals(a)["med_err"], metric_intervals(b)["med_err"]
    assert paired["high"] - paired["low"] < 0.5 * min(ia[1] - ia[0], ib[1] - ib[0])
    assert paired["low"] <= paired["difference"] <= paired["high"]


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="non-finite"):
        metric_intervals([1.0, np.nan, 3.0])
    with pytest.raises(ValueError, match="same images"):
        paired_difference(np.ones(5), np.ones(6))
    with pytest.raises(ValueError, match="1-D"):
        metric_intervals(np.ones((3, 2)))


def test_seeded_difference_of_a_shifted_model_is_exact_and_seed_spread_shows():
    from mvkp_jax.bootstrap import seeded_difference
    rng = np.random.default_rng(0)
    b = rng.uniform(0, 60, (3, 400))
    shift = np.array([[2.0], [4.0], [6.0]])        # seed s: model A worse by 2, 4, 6 degrees
    d = seeded_difference(b + shift, b, num_resamples=500)["med_err"]
    assert d["difference"] == pytest.approx(4.0)
    assert d["per_seed"] == pytest.approx([2.0, 4.0, 6.0])
    assert d["seed_sd"] == pytest.approx(2.0)
    # Resampling seeds: the interval spans the per-seed range, not a point.
    assert 2.0 - 1e-9 <= d["low"] < 4.0 < d["high"] <= 6.0 + 1e-9


def test_seeded_difference_of_identical_models_is_zero_and_bad_shapes_fail():
    from mvkp_jax.bootstrap import seeded_difference
    e = np.random.default_rng(1).uniform(0, 90, (2, 50))
    d = seeded_difference(e, e, num_resamples=200)
    assert d["acc_pi_6"]["low"] == d["acc_pi_6"]["high"] == 0.0
    with pytest.raises(ValueError, match=r"\(S, B\) arrays"):
        seeded_difference(e, e[:, :10])


def test_seeded_interval_mean_over_seeds_and_its_interval_contain_the_truth():
    from mvkp_jax.bootstrap import seeded_interval
    rng = np.random.default_rng(2)
    e = rng.uniform(0, 180, (3, 3000))          # median 90, Acc_pi/6 = 1/6
    m = seeded_interval(e, num_resamples=300)
    assert m["med_err"]["value"] == pytest.approx(np.median(e, axis=1).mean())
    assert m["med_err"]["low"] < 90.0 < m["med_err"]["high"]
    assert m["acc_pi_6"]["low"] < 1 / 6 < m["acc_pi_6"]["high"]
    assert m["acc_pi_6"]["high"] - m["acc_pi_6"]["low"] < 0.05


def test_seeded_curve_difference_matches_direct_curves_and_the_scalar_interval():
    from mvkp_jax.bootstrap import seeded_curve_difference, seeded_difference
    from mvkp_jax.metrics import viewpoint_metrics
    rng = np.random.default_rng(3)
    b = rng.uniform(0, 180, (3, 500))
    a = b * rng.uniform(0.5, 1.0, (3, 500))                 # A is never worse than B
    d = seeded_curve_difference(a, b, num_resamples=300)
    direct = np.mean([np.subtract(viewpoint_metrics(x)["acc_curve"]["acc"],
                                  viewpoint_metrics(y)["acc_curve"]["acc"])
                      for x, y in zip(a, b)], axis=0)
    np.testing.assert_allclose(d["difference"], direct, atol=1e-12)
    assert d["theta_deg"] == list(np.arange(181.0))
    assert np.all(np.asarray(d["low"]) <= np.asarray(d["difference"]) + 1e-12)
    assert np.all(np.asarray(d["difference"]) <= np.asarray(d["high"]) + 1e-12)
    assert min(d["low"][1:180]) >= 0.0                         # no resample can favour B
    # At theta = 30 the curve's interval is seeded_difference's Acc_pi/6 one: same draws.
    at30 = seeded_curve_difference(a, b, [30.0], num_resamples=300)
    scalar = seeded_difference(a, b, num_resamples=300)["acc_pi_6"]
    assert at30["low"][0] == pytest.approx(scalar["low"])
    assert at30["high"][0] == pytest.approx(scalar["high"])
    np.testing.assert_allclose(np.ravel(at30["per_seed"]), scalar["per_seed"], atol=1e-12)
    with pytest.raises(ValueError, match="increasing"):
        seeded_curve_difference(a, b, [30.0, 15.0])


def test_every_accuracy_of_the_paper_gets_an_interval():
    from mvkp_jax.bootstrap import seeded_difference
    from mvkp_jax.metrics import ACC_THRESHOLDS_DEG
    rng = np.random.default_rng(4)
    b = rng.uniform(0, 60, (2, 400))
    d = seeded_difference(b, b + 100.0, num_resamples=200)     # B misses every threshold
    for key, t in ACC_THRESHOLDS_DEG.items():
        assert d[key]["difference"] == pytest.approx(np.mean(b < t)), key
    assert set(metric_intervals(b[0], num_resamples=100)) == {"med_err", *ACC_THRESHOLDS_DEG}


def test_accuracy_ratio_of_two_image_sets():
    from mvkp_jax.bootstrap import accuracy_ratio

    a = np.array([5.0, 10.0, 50.0, 90.0])       # Acc_pi/6 0.5
    b = np.array([1.0, 2.0, 3.0, 4.0, 100.0])   # Acc_pi/6 0.8
    r = accuracy_ratio(a, b, num_resamples=500)
    assert r["ratio"] == pytest.approx(0.5 / 0.8)
    assert r["low"] <= r["ratio"] <= r["high"]
    assert accuracy_ratio(a, np.array([40.0, 50.0])) == {"ratio": None, "low": None,
                                                         "high": None}


def test_paired_ratio_difference_by_hand_and_its_symmetries():
    from mvkp_jax.bootstrap import paired_ratio_difference

    shifted_a = np.array([5.0, 10.0, 50.0, 90.0])          # Acc_pi/6 0.5
    base_a = np.array([1.0, 2.0, 3.0, 4.0, 100.0])         # 0.8
    shifted_b = np.array([5.0, 60.0, 50.0, 90.0])          # 0.25
    base_b = np.array([1.0, 2.0, 3.0, 40.0, 100.0])        # 0.6
    d = paired_ratio_difference(shifted_a, base_a, shifted_b, base_b, num_resamples=500)
    assert d["difference"] == pytest.approx(0.5 / 0.8 - 0.25 / 0.6)
    assert d["low"] <= d["difference"] <= d["high"]
    swapped = paired_ratio_difference(shifted_b, base_b, shifted_a, base_a, num_resamples=500)
    assert swapped["difference"] == pytest.approx(-d["difference"])
    assert (swapped["low"], swapped["high"]) == pytest.approx((-d["high"], -d["low"]))
    same = paired_ratio_difference(shifted_a, base_a, shifted_a, base_a, num_resamples=200)
    assert same == {"difference": 0.0, "low": 0.0, "high": 0.0}  # paired: no noise at all
    assert paired_ratio_difference(shifted_a, np.array([40.0, 50.0]), shifted_b,
                                   np.array([1.0, 50.0]))["difference"] is None
    with pytest.raises(ValueError, match="same images"):
        paired_ratio_difference(shifted_a, base_a, shifted_b[:3], base_b)


def test_paired_ratio_difference_covers_the_true_value():
    """Two models' hits drawn at known rates, correlated per image: the 95% interval covers
    the true difference of ratios about 95% of the time."""
    from mvkp_jax.bootstrap import paired_ratio_difference

    rng = np.random.default_rng(0)
    rates = {"shifted": (0.5, 0.45), "base": (0.7, 0.6)}
    truth = 0.5 / 0.7 - 0.45 / 0.6
    covered = []
    for trial in range(150):
        errors = {}
        for name, (pa, pb) in rates.items():
            u = rng.random(300)  # one draw per image for both models: correlated hits
            errors[name] = (np.where(u < pa, 10.0, 90.0), np.where(u < pb, 10.0, 90.0))
        d = paired_ratio_difference(errors["shifted"][0], errors["base"][0],
                                    errors["shifted"][1], errors["base"][1],
                                    num_resamples=400, seed=trial)
        covered.append(d["low"] <= truth <= d["high"])
    assert 0.88 <= np.mean(covered) <= 0.995


def test_independent_difference_and_unpaired_ratio_difference():
    from mvkp_jax.bootstrap import (independent_difference, paired_difference,
                                    paired_ratio_difference, ratio_difference)

    a = np.array([5.0, 50.0, 10.0, 60.0, 1.0])   # Acc_pi/6 3/5
    b = np.array([5.0, 50.0, 70.0])               # 1/3, another (smaller) image set
    d = independent_difference(a, b, num_resamples=500)["acc_pi_6"]
    assert d["difference"] == pytest.approx(3 / 5 - 1 / 3)
    assert d["low"] < d["difference"] < d["high"]
    # On identical sets the unpaired interval is wide where the paired one is 0.
    same_unpaired = independent_difference(a, a, num_resamples=500)["acc_pi_6"]
    assert same_unpaired["difference"] == 0.0 and same_unpaired["low"] < 0 < same_unpaired["high"]
    assert paired_difference(a, a, num_resamples=200)["acc_pi_6"]["high"] == 0.0
    shifted = np.array([5.0, 80.0, 90.0, 10.0])   # 2/4, the same images for both models
    r = ratio_difference(shifted, a, shifted, b, paired_shifted=True, paired_base=False,
                         num_resamples=500)
    assert r["difference"] == pytest.approx(0.5 / (3 / 5) - 0.5 / (1 / 3))
    assert r["low"] < r["difference"] < r["high"]
    with pytest.raises(ValueError, match="same images"):
        ratio_difference(shifted, a, shifted, b, paired_shifted=True, paired_base=True)
    # Both paired: the same draws as paired_ratio_difference.
    assert (ratio_difference(shifted, a, shifted[::-1], a, paired_shifted=True,
                             paired_base=True, num_resamples=300)
            == paired_ratio_difference(shifted, a, shifted[::-1], a, num_resamples=300))


# ------------------------------------------------------------------ groups (cluster bootstrap)

def _eight_views_of_each(n_objects: int, seed: int = 0):
    """Errors where each object's 8 images score alike: (unique (n,), all (8n,), groups (8n,))."""
    unique = np.random.default_rng(seed).exponential(30.0, n_objects)
    return unique, np.repeat(unique, 8), np.repeat(np.arange(n_objects), 8)


def test_weighted_median_is_numpys_median_of_the_drawn_images():
    rng = np.random.default_rng(3)
    errors = rng.exponential(20.0, 9)
    weights = rng.integers(0, 4, (50, 9))
    weights[:, 0] += 1  # every resample draws something
    from mvkp_jax.bootstrap import _weighted_median
    expected = [np.median(np.repeat(errors, w)) for w in weights]
    np.testing.assert_allclose(_weighted_median(errors, weights), expected)


def test_groups_of_identical_copies_give_the_interval_of_one_copy_each():
    # Eight identical views of an object carry the information of one: resampling objects
    # gives the same interval as the 75 objects alone; resampling images is about sqrt(8)
    # times too narrow.
    unique, errors, groups = _eight_views_of_each(75)
    one_each = metric_intervals(unique, num_resamples=4000)
    by_object = metric_intervals(errors, groups=groups, num_resamples=4000)
    by_image = metric_intervals(errors, num_resamples=4000)
    for key in ("acc_pi_6", "med_err"):
        width_unique = one_each[key][1] - one_each[key][0]
        width_groups = by_object[key][1] - by_object[key][0]
        width_images = by_image[key][1] - by_image[key][0]
        assert width_groups == pytest.approx(width_unique, rel=0.2)
        assert width_images < 0.55 * width_groups  # 1 / sqrt(8) = 0.35, plus noise


def test_singleton_groups_agree_with_resampling_images():
    rng = np.random.default_rng(1)
    a = rng.exponential(30.0, 600)
    b = a + rng.normal(0.0, 8.0, 600)
    ids = np.arange(600)[::-1]  # any labels
    for key in ("acc_pi_6", "med_err"):
        lo, hi = metric_intervals(a)[key]
        glo, ghi = metric_intervals(a, groups=ids)[key]
        assert glo == pytest.approx(lo, abs=0.15 * (hi - lo))
        assert ghi == pytest.approx(hi, abs=0.15 * (hi - lo))
    plain, grouped = paired_difference(a, b), paired_difference(a, b, groups=ids)
    assert grouped["acc_pi_6"]["difference"] == plain["acc_pi_6"]["difference"]
    width = plain["acc_pi_6"]["high"] - plain["acc_pi_6"]["low"]
    assert grouped["acc_pi_6"]["low"] == pytest.approx(plain["acc_pi_6"]["low"], abs=0.15 * width)


def test_grouped_differences_and_ratios_widen_with_shared_objects():
    from mvkp_jax.bootstrap import accuracy_ratio, independent_difference, ratio_difference
    _, a, groups = _eight_views_of_each(60, seed=2)
    _, b, groups_b = _eight_views_of_each(60, seed=5)
    shifted = a + 10.0  # a worse model on the same objects
    for grouped, plain in (
            (paired_difference(shifted, a, groups=groups), paired_difference(shifted, a)),
            (independent_difference(a, b, groups_a=groups, groups_b=groups_b),
             independent_difference(a, b))):
        g, p = grouped["acc_pi_6"], plain["acc_pi_6"]
        assert g["difference"] == p["difference"]
        assert g["high"] - g["low"] > 2.0 * (p["high"] - p["low"])
    ratio_g = accuracy_ratio(a, b, groups_a=groups, groups_b=groups_b)
    ratio_p = accuracy_ratio(a, b)
    assert ratio_g["ratio"] == pytest.approx(ratio_p["ratio"])
    assert ratio_g["high"] - ratio_g["low"] > 2.0 * (ratio_p["high"] - ratio_p["low"])
    kwargs = dict(paired_shifted=True, paired_base=True)
    rd_g = ratio_difference(shifted, a, b, b, groups=(groups, groups, groups_b, groups_b),
                            **kwargs)
    rd_p = ratio_difference(shifted, a, b, b, **kwargs)
    assert rd_g["difference"] == pytest.approx(rd_p["difference"])
    assert rd_g["high"] - rd_g["low"] > 2.0 * (rd_p["high"] - rd_p["low"])


def test_bad_groups_name_the_problem():
    from mvkp_jax.bootstrap import independent_difference, ratio_difference
    errors = np.arange(10.0)
    with pytest.raises(ValueError, match=r"groups must give one group id per image: shape \(10,\)"):
        metric_intervals(errors, groups=np.arange(9))
    with pytest.raises(ValueError, match="groups_a and groups_b together"):
        independent_difference(errors, errors, groups_a=np.arange(10))
    with pytest.raises(ValueError, match="all four"):
        ratio_difference(errors, errors, errors, errors, paired_shifted=True, paired_base=True,
                         groups=(np.arange(10), None, np.arange(10), np.arange(10)))


def test_seeded_groups_of_identical_copies_give_the_image_interval_of_one_copy_each():
    """8 identical views per object, resampled by object: every resample is the one-copy
    resample with each image repeated 8 times, which leaves medians and accuracies as they
    are, so the intervals equal the one-copy image intervals (the draws use the same rng)."""
    from mvkp_jax.bootstrap import seeded_curve_difference, seeded_difference, seeded_interval
    rng = np.random.default_rng(5)
    b = rng.uniform(0, 90, (3, 60))
    a = b * rng.uniform(0.4, 1.3, (3, 60))
    # The 480 views in shuffled order, labelled by any ids increasing with the object (so
    # that group k is object k and both bootstraps draw the same objects).
    copies = rng.permutation(np.repeat(np.arange(60), 8))
    a8, b8, ids = a[:, copies], b[:, copies], 3 * copies + 100
    for grouped, plain in (
            (seeded_difference(a8, b8, groups=ids, num_resamples=300),
             seeded_difference(a, b, num_resamples=300)),
            (seeded_interval(a8, groups=ids, num_resamples=300),
             seeded_interval(a, num_resamples=300))):
        for key in plain:
            for field in ("low", "high", "per_seed"):
                np.testing.assert_allclose(grouped[key][field], plain[key][field],
                                           atol=1e-12, err_msg=f"{key} {field}")
    curve8 = seeded_curve_difference(a8, b8, [10.0, 30.0], groups=ids, num_resamples=200)
    curve = seeded_curve_difference(a, b, [10.0, 30.0], num_resamples=200)
    np.testing.assert_allclose(curve8["low"], curve["low"], atol=1e-12)
    np.testing.assert_allclose(curve8["high"], curve["high"], atol=1e-12)
    # Resampling the 480 images as independent draws is far too narrow for 60 objects.
    wide = seeded_difference(a8, b8, groups=ids, num_resamples=300)["acc_pi_6"]
    narrow = seeded_difference(a8, b8, num_resamples=300)["acc_pi_6"]
    assert narrow["high"] - narrow["low"] < 0.75 * (wide["high"] - wide["low"])


def test_seeded_singleton_groups_are_the_image_bootstrap_and_bad_groups_fail():
    from mvkp_jax.bootstrap import seeded_difference
    rng = np.random.default_rng(6)
    a, b = rng.uniform(0, 90, (2, 80)), rng.uniform(0, 90, (2, 80))
    grouped = seeded_difference(a, b, groups=np.arange(80), num_resamples=200)
    plain = seeded_difference(a, b, num_resamples=200)
    for key in plain:
        assert grouped[key]["low"] == pytest.approx(plain[key]["low"], abs=1e-12)
        assert grouped[key]["high"] == pytest.approx(plain[key]["high"], abs=1e-12)
    with pytest.raises(ValueError, match=r"groups must give one group id per image"):
        seeded_difference(a, b, groups=np.arange(79))


def test_seeded_groups_of_unequal_size_draw_whole_groups():
    """Groups of 1, 2 and 5 images, each image's error its group's id: a resample's images
    are whole groups, so the number of images with each error is a multiple of its size."""
    from mvkp_jax.bootstrap import _column_sampler
    ids = np.array([2, 0, 2, 1, 2, 1, 2, 2])       # sizes 1, 2, 5, shuffled
    draw = _column_sampler(ids.size, ids)
    rng = np.random.default_rng(7)
    sizes = np.bincount(ids)
    for _ in range(50):
        cols = draw(rng)
        assert cols.shape[0] == 1
        counts = np.bincount(ids[cols.ravel()], minlength=3)
        assert np.all(counts % sizes == 0)
        assert counts.sum() == cols.size and np.sum(counts // sizes) == 3
        for g in range(3):  # every drawn copy of a group brings each of its images once
            per_image = np.bincount(cols.ravel(), minlength=ids.size)[ids == g]
            assert np.all(per_image == per_image[0])


def test_negative_group_ids_are_groups_of_one_and_known_groups_drops_all_unknown():
    from mvkp_jax.bootstrap import _group_ids, known_groups
    ids = _group_ids("groups", np.array([7, -1, 7, 3, -1, 3]), 6)
    assert ids[0] == ids[2] and ids[3] == ids[5]           # the known objects stay together
    assert len({ids[1], ids[4], ids[0], ids[3]}) == 4       # each unknown image alone
    assert sorted(set(ids.tolist())) == [0, 1, 2, 3]
    assert known_groups(np.full(5, -1)) is None and known_groups(None) is None
    assert known_groups(np.full(5, 3)) is None  # one object: resample images instead
    np.testing.assert_array_equal(known_groups([-1, 2]), [-1, 2])
    assert known_groups(np.array(["a", "b"])) is not None  # string ids are all known


def test_one_object_has_no_interval_rather_than_a_zero_wide_one():
    from mvkp_jax.bootstrap import (accuracy_ratio, paired_ratio_difference,
                                    seeded_curve_difference, seeded_difference)
    e = np.array([5.0, 50.0, 10.0, 90.0])
    one = np.zeros(4, int)
    assert all(np.isnan(v).all() for v in metric_intervals(e, groups=one).values())
    d = paired_difference(e, e + 25.0, groups=one)["acc_pi_6"]  # 0.5 of A's below pi/6
    assert d["difference"] == pytest.approx(0.5) and np.isnan(d["low"])
    r = accuracy_ratio(e, e, groups_a=one, groups_b=np.arange(4))
    assert r["ratio"] == 1.0 and np.isnan(r["high"])
    rd = paired_ratio_difference(e, e, e, e, groups=(one, one, one, one))
    assert rd["difference"] == 0.0 and np.isnan(rd["low"])
    s = seeded_difference(np.stack([e, e]), np.stack([e, e + 1]), groups=one)["med_err"]
    assert np.isnan(s["low"]) and s["difference"] == pytest.approx(-0.5)  # seeds: 0, -1
    c = seeded_curve_difference(np.stack([e, e]), np.stack([e, e]), [10.0, 60.0], groups=one)
    assert np.isnan(c["low"]).all() and len(c["low"]) == 2
    # Two objects are enough for an interval.
    assert not np.isnan(metric_intervals(e, groups=[0, 0, 1, 1])["acc_pi_6"][0])
