"""The test-time flip: the mirror convention, the bin permutations, equivariance end to end."""

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest
from flax import nnx

from experiments.configs import smoke
from mvkp_jax import geometry
from mvkp_jax.calibration import PlattCalibration
from mvkp_jax.decoding import decode_angles
from mvkp_jax.geometry import AngleBins, make_pose_bins, mirror_angles, rotation_matrix
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.model_config import baseline_config, uses_test_time_flip
from mvkp_jax.models.pose_model import ViewpointBaseline
from mvkp_jax.test_time_flip import (
    flip_averaged_logits,
    mirror_logits,
    mirror_permutation,
    with_test_time_flip,
)


def test_mirrored_image_shows_the_mirrored_pose():
    # Mirroring camera x (the image's u) and the object's left-right axis (Pascal3D+ x).
    m = np.diag([-1.0, 1.0, 1.0])
    rng = np.random.default_rng(0)
    angles = np.stack([rng.uniform(0, 360, 50), rng.uniform(-80, 80, 50),
                       rng.uniform(-170, 170, 50)], -1)
    mirrored = mirror_angles(angles)
    np.testing.assert_allclose(m @ rotation_matrix(*angles.T) @ m,
                               rotation_matrix(*mirrored.T), atol=1e-12)
    np.testing.assert_allclose(mirrored[:, 1], angles[:, 1])
    assert np.all((mirrored[:, 0] >= 0) & (mirrored[:, 0] < 360))
    np.testing.assert_allclose(mirror_angles(mirrored), angles, atol=1e-9)
    np.testing.assert_array_equal(mirror_angles([[0.0, 10.0, 0.0]]), [[0.0, 10.0, 0.0]])


def test_mirror_angles_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        mirror_angles(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        mirror_angles([[np.nan, 0.0, 0.0]])


@pytest.mark.parametrize("bins", [AngleBins(360, 0.0, 360.0, True), AngleBins(36, 0.0, 360.0, True),
                                  AngleBins(50, -25.0, 25.0, False),
                                  AngleBins(7, -180.0, 180.0, True)])
def test_mirror_permutation_maps_each_centre_to_its_negative(bins):
    perm = mirror_permutation(bins, -1.0)
    assert sorted(perm) == list(range(bins.num_bins))       # a permutation
    np.testing.assert_array_equal(perm[perm], np.arange(bins.num_bins))  # an involution
    centres = bins.decode(np.arange(bins.num_bins))
    np.testing.assert_allclose(geometry.wrap_degrees(centres[perm] + centres), 0.0, atol=1e-9)
    np.testing.assert_array_equal(mirror_permutation(bins, 1.0), np.arange(bins.num_bins))


def test_mirror_permutation_of_the_default_azimuth_bins_by_hand():
    # 1-degree bins on [0, 360): bin i (centre i + 0.5) mirrors to 359 - i.
    perm = mirror_permutation(AngleBins(360, 0.0, 360.0, True), -1.0)
    np.testing.assert_array_equal(perm, 359 - np.arange(360))


def test_an_asymmetric_range_is_refused():
    with pytest.raises(ValueError, match="not symmetric about 0"):
        mirror_permutation(AngleBins(50, -20.0, 30.0, False), -1.0)


def test_flip_average_of_a_mirror_pair_is_the_distribution_itself():
    bins = make_pose_bins((36, 18, 10))
    rng = np.random.default_rng(1)
    logits = {k: jnp.asarray(rng.standard_normal((4, n)), jnp.float32)
              for k, n in zip(("azimuth", "elevation", "tilt"), bins.counts)}
    flipped = mirror_logits(logits, bins)  # what a perfectly mirror-consistent model gives
    combined = flip_averaged_logits(logits, flipped, bins)
    for k in logits:
        np.testing.assert_allclose(jax.nn.softmax(combined[k]), jax.nn.softmax(logits[k]),
                                   rtol=1e-5, atol=1e-7)
    # Elevation is never permuted; azimuth is.
    np.testing.assert_array_equal(flipped["elevation"], logits["elevation"])
    assert not np.allclose(flipped["azimuth"], logits["azimuth"])


def _smoke_baseline_estimator(flip: bool) -> PoseEstimator:
    config = smoke.get_config()
    config.method = "baseline"
    config.pose.test_time_flip = flip
    model = ViewpointBaseline(baseline_config(config), rngs=nnx.Rngs(3))
    return PoseEstimator(config, model)


def test_the_flipped_image_gets_exactly_the_mirrored_angles():
    est = _smoke_baseline_estimator(True)
    assert est.test_time_flip
    s = est.image_size
    images = np.random.default_rng(2).random((3, s, s, 3)).astype(np.float32)
    out = est.predict(images)
    out_flipped = est.predict(images[:, :, ::-1])
    pred = np.stack([out["azimuth"], out["elevation"], out["tilt"]], -1)
    pred_f = np.stack([out_flipped["azimuth"], out_flipped["elevation"], out_flipped["tilt"]], -1)
    gap = pred_f - mirror_angles(pred)
    gap[:, 0] = geometry.wrap_degrees(gap[:, 0])
    np.testing.assert_allclose(gap, 0.0, atol=1e-3)
    np.testing.assert_allclose(out_flipped["raw_confidence"], out["raw_confidence"], rtol=1e-5)


def test_the_flip_is_the_mean_of_the_two_passes_log_probabilities():
    plain, flip = _smoke_baseline_estimator(False), _smoke_baseline_estimator(True)
    s = plain.image_size
    images = jnp.asarray(np.random.default_rng(4).random((2, s, s, 3)), jnp.float32)
    a, b = plain.logits_fn(images), plain.logits_fn(images[:, :, ::-1])
    expected = flip_averaged_logits(a, b, plain.bins)
    got = flip.logits_fn(images)
    for k in expected:
        np.testing.assert_allclose(got[k], expected[k], rtol=1e-5, atol=1e-5)
    # and differs from one pass
    assert not np.allclose(decode_angles(got, plain.bins)[0], decode_angles(a, plain.bins)[0])


def test_with_test_time_flip_is_one_batch_of_twice_the_images():
    bins = make_pose_bins((36, 18, 10))
    seen = []

    def logits_fn(x):
        seen.append(x.shape)
        b = x.shape[0]
        return {k: jnp.zeros((b, n)) for k, n in zip(("azimuth", "elevation", "tilt"),
                                                     bins.counts)}

    with_test_time_flip(logits_fn, bins)(jnp.zeros((5, 8, 8, 3)))
    assert seen == [(10, 8, 8, 3)]


def test_old_workdirs_and_calibrations_default_to_no_flip():
    config = ml_collections.ConfigDict({"pose": {"decode": "soft"}})
    assert not uses_test_time_flip(config)
    assert PlattCalibration(a=1.0, b=0.0, n=3, num_correct=1).test_time_flip is False
    assert uses_test_time_flip(smoke.get_config())  # the default config turns it on
