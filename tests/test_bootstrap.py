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
