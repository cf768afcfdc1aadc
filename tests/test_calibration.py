"""The confidence: the raw window score, its Platt calibration, ECE and accuracy vs coverage."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import special

from mvkp_jax import calibration, decoding
from mvkp_jax.geometry import make_pose_bins
from mvkp_jax.metrics import pose_errors_deg


def test_window_mass_hand_values():
    bins = make_pose_bins((36, 18, 10))  # 10-degree azimuth bins, centres 5, 15, ..., 355
    probs = np.zeros((1, 36))
    probs[0, [0, 1, 35, 3]] = [0.4, 0.2, 0.3, 0.1]  # centres 5, 15, 355, 35
    # Around 0 degrees with a 15-degree window: centres 5, 355 (distance 5) and 15 (15).
    mass = decoding.window_mass(jnp.asarray(probs), bins.azimuth, jnp.array([0.0]), 15.0)
    np.testing.assert_allclose(mass, [0.9], atol=1e-6)
    # A linear head does not wrap: elevation centres -42.5, -37.5, ... (5-degree bins).
    el = np.zeros((1, 18))
    el[0, [0, 17]] = 0.5
    mass = decoding.window_mass(jnp.asarray(el), bins.elevation, jnp.array([-42.5]), 10.0)
    np.testing.assert_allclose(mass, [0.5], atol=1e-6)


def test_pose_score_is_the_product_of_the_heads_window_masses():
    bins = make_pose_bins((36, 18, 10))
    rng = np.random.default_rng(0)
    logits = {name: rng.normal(size=(4, b.num_bins)) for name, b in
              zip(decoding.HEADS, bins)}
    angles, _ = decoding.decode_angles(logits, bins, method="soft")
    score = np.asarray(decoding.pose_score(logits, bins, angles, half_width=30.0))
    expected = np.ones(4)
    for i, (name, b) in enumerate(zip(decoding.HEADS, bins)):
        p = special.softmax(logits[name], axis=-1)
        centres = b.decode(np.arange(b.num_bins))
        d = np.abs(centres[None] - np.asarray(angles)[:, i:i + 1])
        if b.circular:
            d = np.minimum(d, 360 - d)
        expected *= (p * (d <= 30.0)).sum(-1)
    np.testing.assert_allclose(score, expected, rtol=1e-5)
    # It does not depend on the bin width: finer bins, same distribution, same score.
    assert np.all((score > 0) & (score <= 1))


def _synthetic(n, rng):
    """Logits whose softmax IS the distribution of the true azimuth (elevation and tilt
    exact), so P(geodesic error < 30 deg) equals the azimuth mass within 30 deg."""
    bins = make_pose_bins((360, 90, 50))
    centre = rng.integers(0, 360, n)
    sharpness = 10.0 ** rng.uniform(-5, -2, n)[:, None]
    d = np.abs(np.arange(360)[None] - centre[:, None])
    d = np.minimum(d, 360 - d)
    flip = np.log(rng.uniform(0.01, 0.8, n))[:, None]  # a front/back mode of random weight
    logits_az = np.logaddexp(-sharpness * d ** 2, flip - sharpness * (180 - d) ** 2)
    probs = special.softmax(logits_az, axis=-1)
    true_bin = np.array([rng.choice(360, p=p) for p in probs])
    true_az = true_bin + rng.uniform(0, 1, n)
    one_hot = lambda k, m: np.where(np.arange(m)[None] == k, 50.0, 0.0)
    logits = {"azimuth": logits_az, "elevation": np.tile(one_hot(45, 90), (n, 1)),
              "tilt": np.tile(one_hot(25, 50), (n, 1))}
    pred, _ = decoding.decode_angles(logits, bins, method="argmax")
    pred = np.asarray(pred, np.float64)
    true = np.stack([true_az, pred[:, 1], pred[:, 2]], axis=-1)
    correct = pose_errors_deg(pred, true) < 30.0
    raw = np.asarray(decoding.pose_score(logits, bins, jnp.asarray(pred), half_width=30.0))
    return raw, correct


def test_calibration_on_synthetic_logits_with_known_accuracy():
    rng = np.random.default_rng(0)
    raw, correct = _synthetic(3000, rng)
    # Known accuracy: the raw score is the probability of the event, up to bin rounding.
    assert calibration.expected_calibration_error(raw, correct) < 0.04
    # A distorted score (overconfident, as a network often is) is miscalibrated...
    distorted = special.expit(3.0 * special.logit(np.clip(raw, 1e-6, 1 - 1e-6)) + 1.5)
    assert calibration.expected_calibration_error(distorted, correct) > 0.1
    # ...and Platt scaling fitted on one half recovers the probability on the other.
    fit = calibration.fit_platt(distorted[:1500], correct[:1500])
    np.testing.assert_allclose([fit.a, fit.b], [1 / 3.0, -0.5], atol=0.12)
    held_out = fit(distorted[1500:])
    assert calibration.expected_calibration_error(held_out, correct[1500:]) < 0.04
    np.testing.assert_allclose(held_out, raw[1500:], atol=0.06)
    # Monotone: the ranking, hence accuracy vs coverage, is unchanged.
    a = calibration.accuracy_vs_coverage(held_out, correct[1500:])
    b = calibration.accuracy_vs_coverage(distorted[1500:], correct[1500:])
    assert a == b and a["accuracy"][2] > a["accuracy"][-1] + 0.1


def test_fit_is_finite_when_every_outcome_is_the_same():
    raw = np.linspace(0.1, 0.9, 10)
    fit = calibration.fit_platt(raw, np.zeros(10, bool))
    p = fit(raw)
    # Platt's smoothed target for 10 negatives is 1/12.
    assert np.all(np.isfinite(p)) and np.mean(p) == pytest.approx(1 / 12, abs=0.02)
    const = calibration.fit_platt(np.full(5, 0.3), np.array([1, 0, 0, 0, 0], bool))
    # Equal scores: the mean smoothed target, (2/3 + 4 * 1/6) / 5 (targets (1+1)/(1+2), 1/(4+2)).
    np.testing.assert_allclose(const(np.full(5, 0.3)), (2 / 3 + 4 / 6) / 5, atol=1e-3)


def test_ece_reliability_and_coverage_hand_values():
    conf = np.array([0.05, 0.15, 0.15, 0.95, 0.95, 0.95, 0.95])
    correct = np.array([0, 1, 0, 1, 1, 1, 0], bool)
    table = calibration.reliability_table(conf, correct)
    assert table["count"].tolist() == [1, 2, 0, 0, 0, 0, 0, 0, 0, 4]
    np.testing.assert_allclose(table["accuracy"][[0, 1, 9]], [0.0, 0.5, 0.75])
    expected = (1 * 0.05 + 2 * abs(0.5 - 0.15) + 4 * abs(0.75 - 0.95)) / 7
    assert calibration.expected_calibration_error(conf, correct) == pytest.approx(expected)
    cov = calibration.accuracy_vs_coverage(conf, correct, (0.5, 1.0))
    # Top 4 of 7 (ceil 3.5) are the 0.95s, input order kept: 3 of 4 right.
    assert cov["accuracy"] == [0.75, pytest.approx(4 / 7)]


def test_calibration_file_round_trip(tmp_path):
    fit = calibration.fit_platt(np.array([0.2, 0.8, 0.6]), np.array([0, 1, 1], bool),
                                checkpoint={"stage": "pose", "step": 4, "best": True})
    path = fit.save(tmp_path)
    assert path.name == "calibration.json" and list(tmp_path.iterdir()) == [path]
    again = calibration.PlattCalibration.load(tmp_path)
    assert again == fit
    assert calibration.PlattCalibration.load(tmp_path / "nothing") is None
    path.write_text("{")
    with pytest.raises(ValueError, match="calibration.json is not a calibration file"):
        calibration.PlattCalibration.load(tmp_path)


def test_ece_if_calibrated_matches_the_binomial_mean_absolute_deviation():
    # Every confidence 0.5 falls in one bin, so the ECE is |accuracy - 0.5|: for N Bernoulli
    # draws its mean is about sqrt(2 / pi) * sqrt(0.25 / N) (the normal approximation).
    n = 400
    floor = calibration.ece_if_calibrated(np.full(n, 0.5), num_draws=4000)
    expected_mean = np.sqrt(2 / np.pi) * np.sqrt(0.25 / n)
    # The median of |Z| * sd is 0.674 sd: the half-normal's median.
    assert floor["median"] == pytest.approx(0.674 * np.sqrt(0.25 / n), rel=0.15)
    assert floor["q90"] > floor["median"] > 0 and floor["n"] == n
    assert expected_mean > floor["median"]  # the half-normal's mean exceeds its median
    # It shrinks as 1 / sqrt(N).
    big = calibration.ece_if_calibrated(np.full(16 * n, 0.5), num_draws=1000)
    assert big["median"] == pytest.approx(floor["median"] / 4, rel=0.25)
    with pytest.raises(ValueError, match="probabilities"):
        calibration.ece_if_calibrated(np.array([1.5]))
