"""Tests of mvkp_jax.metrics against independent references (scipy logm, hand computations)."""

import json
from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mvkp_jax import geometry, metrics
from mvkp_jax.metrics import Detection, GroundTruth


def logm_geodesic_deg(r1: np.ndarray, r2: np.ndarray, ord: str | int = "fro") -> float:
    """Reference: ||logm(R1^T R2)|| / sqrt 2 in degrees (Frobenius = correct, 2 = legacy bug)."""
    log = scipy.linalg.logm(r1.T @ r2)
    return float(np.rad2deg(np.linalg.norm(np.real(log), ord) / np.sqrt(2.0)))


def random_angles(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack(
        [rng.uniform(0, 360, n), rng.uniform(-90, 90, n), rng.uniform(-180, 180, n)], axis=-1
    )


def axis_angle(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    return Rotation.from_rotvec(np.deg2rad(degrees) * axis / np.linalg.norm(axis)).as_matrix()


# ------------------------------------------------------------------ geodesic distance


def test_geodesic_matches_logm_frobenius_on_random_poses():
    rng = np.random.default_rng(0)
    pred, gt = random_angles(rng, 200), random_angles(rng, 200)
    r1, r2 = geometry.rotation_matrix(*pred.T), geometry.rotation_matrix(*gt.T)
    ours = metrics.geodesic_distance_deg(r1, r2)
    ref = np.array([logm_geodesic_deg(a, b) for a, b in zip(r1, r2)])
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    np.testing.assert_allclose(metrics.pose_errors_deg(pred, gt), ref, atol=1e-6)


@pytest.mark.parametrize("degrees", [1e-3, 0.01, 0.1, 1.0, 179.0, 179.9, 179.99])
def test_geodesic_near_zero_and_near_180(degrees):
    base = Rotation.from_euler("zyx", [10.0, -20.0, 35.0], degrees=True).as_matrix()
    other = base @ axis_angle([1.0, 2.0, -3.0], degrees)
    d = metrics.geodesic_distance_deg(base, other)
    assert d == pytest.approx(logm_geodesic_deg(base, other), abs=1e-6)
    assert d == pytest.approx(degrees, abs=1e-6)


def test_geodesic_broadcasts():
    rng = np.random.default_rng(1)
    r1 = Rotation.random(5, random_state=rng).as_matrix()
    r2 = Rotation.random(random_state=rng).as_matrix()
    d = metrics.geodesic_distance_deg(r1, r2)
    assert d.shape == (5,)
    np.testing.assert_allclose(d, [logm_geodesic_deg(a, r2) for a in r1], atol=1e-6)


def test_known_30_degree_rotation_and_legacy_mode():
    r = Rotation.from_euler("xyz", [5.0, 40.0, -70.0], degrees=True).as_matrix()
    assert metrics.geodesic_distance_deg(r, r @ axis_angle([0.3, -1.0, 0.5], 30.0)) == (
        pytest.approx(30.0, abs=1e-9)
    )
    # A pure elevation change is a rotation about the camera's x axis: exactly 30 degrees.
    pred, gt = np.array([[40.0, 40.0, 5.0]]), np.array([[40.0, 10.0, 5.0]])
    assert metrics.pose_errors_deg(pred, gt)[0] == pytest.approx(30.0, abs=1e-9)
    assert metrics.pose_errors_deg(pred, gt, legacy_sqrt2=True)[0] == pytest.approx(
        21.2132034, abs=1e-6
    )


def test_legacy_mode_equals_matlab_spectral_norm_of_logm():
    rng = np.random.default_rng(2)
    pred, gt = random_angles(rng, 50), random_angles(rng, 50)
    r1, r2 = geometry.rotation_matrix(*pred.T), geometry.rotation_matrix(*gt.T)
    ref = [logm_geodesic_deg(a, b, ord=2) for a, b in zip(r1, r2)]
    legacy = metrics.pose_errors_deg(pred, gt, legacy_sqrt2=True)
    np.testing.assert_allclose(legacy, ref, atol=1e-6)


def look_at_rotation(azimuth: float, elevation: float, tilt: float) -> np.ndarray:
    """Independent camera: look-at from the ShapeNet-frame eye with +y up, then roll.

    Rows are the camera's right, up and backward axes (OpenGL); the roll rotates the image
    plane by +tilt counter-clockwise (as Pascal3D+'s R2d before the y flip).
    """
    eye = geometry.camera_position(azimuth, elevation, 1.0)
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    c, s = np.cos(np.deg2rad(tilt)), np.sin(np.deg2rad(tilt))
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return roll @ np.stack([right, up, -forward])


def test_error_is_invariant_to_the_euler_convention():
    rng = np.random.default_rng(3)
    pred = random_angles(rng, 40)
    gt = random_angles(rng, 40)
    pred[:, 1], gt[:, 1] = rng.uniform(-80, 80, 40), rng.uniform(-80, 80, 40)  # look-at poles
    expected = metrics.pose_errors_deg(pred, gt)

    look_at = [
        metrics.geodesic_distance_deg(look_at_rotation(*p), look_at_rotation(*g))
        for p, g in zip(pred, gt)
    ]
    np.testing.assert_allclose(look_at, expected, atol=1e-6)
    # The look-at rows are the ShapeNet-frame camera rotation itself.
    np.testing.assert_allclose(
        look_at_rotation(*pred[0]), geometry.object_to_camera_rotation(*pred[0]), atol=1e-12
    )
    # scipy's intrinsic z-x-z sequence, i.e. Euler angles (tilt, e - 90, -a).
    def zxz(a):
        return Rotation.from_euler("ZXZ", [a[2], a[1] - 90.0, -a[0]], degrees=True).as_matrix()

    scipy_err = [metrics.geodesic_distance_deg(zxz(p), zxz(g)) for p, g in zip(pred, gt)]
    np.testing.assert_allclose(scipy_err, expected, atol=1e-6)
    # The comparison can fail: the opposite tilt sign changes the errors.
    flipped = [
        metrics.geodesic_distance_deg(look_at_rotation(*p[:2], -p[2]), look_at_rotation(*g))
        for p, g in zip(pred, gt)
    ]
    assert np.max(np.abs(np.array(flipped) - expected)) > 1.0


def test_pose_errors_reject_bad_input():
    good = np.zeros((2, 3))
    with pytest.raises(ValueError, match="pred_angles"):
        metrics.pose_errors_deg(np.zeros((2, 2)), good)
    with pytest.raises(ValueError, match="gt_angles"):
        metrics.pose_errors_deg(good, np.array([[0.0, np.nan, 0.0], [0, 0, 0]]))
    with pytest.raises(ValueError, match="differ in shape"):
        metrics.pose_errors_deg(good, np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"R1 must have shape \(\.\.\., 3, 3\)"):
        metrics.geodesic_distance_deg(np.eye(2), np.eye(3))


# ------------------------------------------------------------------ MedErr, Acc_theta


def test_viewpoint_metrics_on_hand_built_errors():
    errs = [5.0, 15.0, 22.5, 29.9, 30.0, 100.0]
    m = metrics.viewpoint_metrics(errs)
    assert m["med_err"] == pytest.approx((22.5 + 29.9) / 2)
    # Strictly below the threshold: 15 is not < 15, 22.5 not < 22.5, 30 not < 30.
    assert m["acc_pi_12"] == pytest.approx(1 / 6)
    assert m["acc_pi_8"] == pytest.approx(2 / 6)
    assert m["acc_pi_6"] == pytest.approx(4 / 6)
    assert m["n"] == 6
    curve = m["acc_curve"]
    assert curve["theta_deg"] == [float(t) for t in range(181)]
    assert curve["acc"][0] == 0.0 and curve["acc"][5] == 0.0 and curve["acc"][6] == 1 / 6
    assert curve["acc"][30] == pytest.approx(4 / 6) and curve["acc"][31] == pytest.approx(5 / 6)
    assert curve["acc"][100] == pytest.approx(5 / 6) and curve["acc"][180] == 1.0
    assert json.loads(json.dumps(m)) == m


def test_viewpoint_metrics_custom_thresholds_and_errors():
    m = metrics.viewpoint_metrics(np.array([[1.0, 3.0], [3.0, 7.0]]), thresholds_deg=[3.0, 3.5])
    assert m["acc_curve"] == {"theta_deg": [3.0, 3.5], "acc": [0.25, 0.75]}
    assert m["med_err"] == 3.0 and m["n"] == 4
    with pytest.raises(ValueError, match="empty"):
        metrics.viewpoint_metrics([])
    with pytest.raises(ValueError, match="non-finite"):
        metrics.viewpoint_metrics([1.0, np.nan])
    with pytest.raises(ValueError, match="thresholds_deg"):
        metrics.viewpoint_metrics([1.0], thresholds_deg=[np.inf])


def test_format_metrics_table():
    table = metrics.format_metrics_table(
        {
            "ours": metrics.viewpoint_metrics([5.0, 15.0, 40.0]),
            "legacy": metrics.viewpoint_metrics([1.0]),
        }
    )
    lines = table.splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header == ["name", "MedErr", "Acc_pi/6", "Acc_pi/8", "Acc_pi/12", "n"]
    ours = [c.strip() for c in lines[2].strip("|").split("|")]
    assert ours == ["ours", "15.00", "0.667", "0.667", "0.333", "3"]
    assert lines[3].startswith("| legacy | 1.00 | 1.000")
    with pytest.raises(ValueError, match="'bad'.*med_err"):
        metrics.format_metrics_table({"bad": {"n": 1}})


# ------------------------------------------------------------------ AVP-n


def test_azimuth_view_bin_is_centred_on_zero():
    az = [-45.0, 0.0, 44.999, 45.0, 134.9, 135.0, 315.0, 314.9, 359.99, 720.0, -1e-15]
    np.testing.assert_array_equal(
        metrics.azimuth_view_bin(az, 4), [0, 0, 0, 1, 1, 2, 0, 3, 0, 0, 0]
    )
    np.testing.assert_array_equal(metrics.azimuth_view_bin([22.4, 22.5, 337.5], 8), [0, 1, 0])
    with pytest.raises(ValueError, match="n"):
        metrics.azimuth_view_bin(0.0, 0)


def test_azimuth_offsets_wrap_to_plus_minus_180():
    gt = np.array([[350.0, 0, 0], [10.0, 0, 0], [0.0, 0, 0], [90.0, 20, 5]])
    pred = np.array([[10.0, 0, 0], [350.0, 0, 0], [180.0, 0, 0], [0.0, 20, 5]])
    np.testing.assert_allclose(metrics.azimuth_offsets_deg(pred, gt), [20, -20, -180, -90])
    with pytest.raises(ValueError, match="differ in shape"):
        metrics.azimuth_offsets_deg(pred[:2], gt)


def test_azimuth_error_modes_by_hand():
    """Pure azimuth errors at zero elevation and tilt (geodesic error = offset), and one
    failure by elevation alone: each image's mode derived by hand."""
    gt = np.zeros((10, 3))
    gt[:, 0] = [0, 100, 30, 200, 300, 10, 45, 170, 250, 0]
    offsets = [10, -40, 120, 91, -134, 136, 180, 0, 29.9, 180]  # az offset of each prediction
    pred = gt.copy()
    pred[:, 0] += offsets
    pred[7, 1] = 50.0                                  # 50 deg elevation error, azimuth right
    # correct: 10, 29.9; near: -40 (error 40), the elevation miss; twin: 30 -> 150 = 180 - 30,
    # 0 -> 180 (also a half turn: the twin's rule comes first); exact quarter: 200 -> 291
    # (the twin would be 340); other quarter: 300 -> 166 (twin 240); other half: 10 -> 146
    # (twin 170, 24 away); exact half: 45 -> 225 (twin 135).
    modes = metrics.azimuth_error_modes(pred, gt)
    chance = modes.pop("chance")
    assert modes == pytest.approx({
        "n": 10, "correct": 0.2, "failed_near": 0.2, "failed_depth_reversal": 0.2,
        "failed_quarter_exact": 0.1, "failed_quarter_other": 0.1, "failed_half_exact": 0.1,
        "failed_half_other": 0.1, "whole_turn": 0.4})
    assert sum(modes[k] for k in metrics.ERROR_MODES) == pytest.approx(1.0)
    assert sum(chance[k] for k in metrics.FAILURE_MODES) == pytest.approx(0.8)
    assert chance["whole_turn"] == pytest.approx(
        sum(chance[k] for k in metrics.WHOLE_TURN_MODES))
    with pytest.raises(ValueError, match="at least one image"):
        metrics.azimuth_error_modes(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="finite"):
        metrics.azimuth_error_modes(np.full((1, 3), np.nan), np.zeros((1, 3)))


def test_azimuth_error_mode_chance_rates_by_arc_lengths():
    """One failure at true azimuth 30: its twin arc is offsets [100, 140]. The circle's arcs
    by the rules, derived by hand: near (-45, 45) 90 degrees; twin 40; exact quarter
    [70, 110] u [-110, -70] less the twin's [100, 110]: 70; other quarter [45, 70) u (110,
    135) on both sides less the twin's (110, 135): 75; exact half |o| >= 160: 40; other half
    [135, 160) on both sides less the twin's [135, 140]: 45 (sum 360)."""
    gt = np.array([[30.0, 0, 0]])
    pred = np.array([[150.0, 0, 0]])
    chance = metrics.azimuth_error_modes(pred, gt)["chance"]
    expected = {"failed_near": 90, "failed_depth_reversal": 40, "failed_quarter_exact": 70,
                "failed_quarter_other": 75, "failed_half_exact": 40, "failed_half_other": 45}
    assert {k: chance[k] for k in expected} == pytest.approx(
        {k: v / 360 for k, v in expected.items()})
    assert chance["whole_turn"] == pytest.approx(150 / 360)
    # A correct image has no chance share: a set of 1 failure and 1 success halves them.
    both = metrics.azimuth_error_modes(np.vstack([pred, gt]), np.vstack([gt, gt]))["chance"]
    assert both["failed_near"] == pytest.approx(45 / 360)


def test_voc_average_precision_by_hand():
    # mrec = [0, .25, .5, .5, .75, 1], envelope of [0, 1, .5, .8, .3, 0] = [1, 1, .8, .8, .3, 0]:
    # .25 * 1 + .25 * .8 + .25 * .3 + .25 * 0 = 0.525.
    ap = metrics.voc_average_precision([0.25, 0.5, 0.5, 0.75], [1.0, 0.5, 0.8, 0.3])
    assert ap == pytest.approx(0.525)
    assert metrics.voc_average_precision([0.5, 1.0], [0.5, 1.0]) == pytest.approx(1.0)
    assert metrics.voc_average_precision([], []) == 0.0
    with pytest.raises(ValueError, match="non-decreasing"):
        metrics.voc_average_precision([0.5, 0.25], [1.0, 1.0])


BOX = (0.0, 0.0, 10.0, 10.0)


def hand_case(d3_azimuth: float) -> tuple[list[Detection], list[GroundTruth]]:
    gts = [
        GroundTruth("a", BOX, azimuth=0.0),
        GroundTruth("a", (20.0, 0.0, 30.0, 10.0), azimuth=90.0),
        GroundTruth("b", BOX, azimuth=180.0),
    ]
    dets = [
        Detection("a", (50.0, 50.0, 60.0, 60.0), 0.6, 0.0),  # IoU 0: FP
        Detection("a", BOX, 0.9, 10.0),  # TP on a/0, bin 0 == bin 0
        Detection("b", BOX, 0.7, d3_azimuth),  # TP on b/0, view bin of d3_azimuth vs 2
        Detection("a", BOX, 0.8, 0.0),  # duplicate of a/0: FP
        Detection("a", (20.0, 0.0, 30.0, 10.0), 0.5, 100.0),  # TP on a/1, bin 1 == bin 1
    ]
    return dets, gts


def test_avp_hand_computed_case():
    # AVP-4, 3 positives. By score: TP, FP, TP (view wrong: 0 vs 180), FP, TP.
    # recall     1/3, 1/3, 2/3, 2/3, 1
    # precision  1,   1/2, 2/3, 1/2, 3/5   envelope at the recall steps: 1, 2/3, 3/5
    # view prec  1,   1/2, 1/3, 1/4, 2/5   envelope at the recall steps: 1, 2/5, 2/5
    # AP  = (1 + 2/3 + 3/5) / 3 = 34/45;   AVP = (1 + 2/5 + 2/5) / 3 = 3/5.
    dets, gts = hand_case(d3_azimuth=0.0)
    out = metrics.average_viewpoint_precision(dets, gts, num_views=4, voc_plus_one=False)
    assert out["ap"] == pytest.approx(float(Fraction(34, 45)))
    assert out["avp"] == pytest.approx(0.6)
    assert (out["num_positives"], out["num_detections"], out["num_views"]) == (3, 5, 4)


def test_view_wrong_true_positive_lowers_avp_only():
    wrong = metrics.average_viewpoint_precision(*hand_case(0.0), num_views=4, voc_plus_one=False)
    right = metrics.average_viewpoint_precision(*hand_case(170.0), num_views=4, voc_plus_one=False)
    assert wrong["ap"] == right["ap"]
    # All true positives view-correct: the view precision is the precision.
    assert right["avp"] == pytest.approx(right["ap"])
    assert wrong["avp"] < right["avp"]


def test_duplicates_are_false_positives():
    gts = [GroundTruth("a", BOX, 0.0), GroundTruth("a", (20.0, 0.0, 30.0, 10.0), 0.0)]
    dets = [
        Detection("a", BOX, 0.9, 0.0),
        Detection("a", (0.0, 0.0, 10.0, 9.0), 0.8, 0.0),  # IoU 0.9 with the matched box
        Detection("a", (20.0, 0.0, 30.0, 10.0), 0.7, 0.0),
    ]
    # recall .5, .5, 1; precision 1, 1/2, 2/3 -> AP = .5 * 1 + .5 * 2/3 = 5/6 (1 if ignored).
    out = metrics.average_viewpoint_precision(dets, gts, num_views=8, voc_plus_one=False)
    assert out["ap"] == pytest.approx(5 / 6)
    assert out["avp"] == pytest.approx(5 / 6)


def test_difficult_boxes_are_ignored():
    gts = [GroundTruth("a", BOX, 0.0), GroundTruth("a", (20.0, 0.0, 30.0, 10.0), 0.0, True)]
    dets = [
        Detection("a", (20.0, 0.0, 30.0, 10.0), 0.9, 0.0),  # on the difficult box: ignored
        Detection("a", BOX, 0.8, 0.0),
        Detection("c", BOX, 0.1, 0.0),  # image without ground truth: FP at full recall
    ]
    # If the first detection counted as FP, AP would be 1/2; as TP, the recall would differ.
    out = metrics.average_viewpoint_precision(dets, gts, num_views=4, voc_plus_one=False)
    assert out["ap"] == pytest.approx(1.0)
    assert out["num_positives"] == 1
    with pytest.raises(ValueError, match="non-difficult"):
        metrics.average_viewpoint_precision(dets, gts[1:], num_views=4)


def test_voc_plus_one_box_convention():
    # Inclusive pixels: areas 100 and 50, intersection 50 -> IoU 0.5 (a match).
    # Continuous: areas 81 and 36, intersection 36 -> IoU 0.444 (a miss).
    gts = [GroundTruth("a", (0.0, 0.0, 9.0, 9.0), 0.0)]
    dets = [Detection("a", (0.0, 0.0, 9.0, 4.0), 1.0, 0.0)]
    assert metrics.average_viewpoint_precision(dets, gts, 4)["ap"] == pytest.approx(1.0)
    assert metrics.average_viewpoint_precision(dets, gts, 4, voc_plus_one=False)["ap"] == 0.0
    loose = metrics.average_viewpoint_precision(dets, gts, 4, 0.44, voc_plus_one=False)
    assert loose["ap"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="iou_threshold"):
        metrics.average_viewpoint_precision(dets, gts, 4, iou_threshold=50.0)


def test_detection_validation_names_the_field():
    with pytest.raises(ValueError, match="x2 >= x1"):
        Detection("a", (10.0, 0.0, 0.0, 10.0), 1.0, 0.0)
    with pytest.raises(ValueError, match="4 finite numbers"):
        GroundTruth("a", (0.0, 0.0, 1.0), 0.0)
    with pytest.raises(ValueError, match="azimuth must be finite"):
        GroundTruth("a", BOX, float("nan"))


# ------------------------------------------------------------------ metric properties

quaternions = st.tuples(*[st.floats(-1.0, 1.0) for _ in range(4)]).filter(
    lambda q: np.linalg.norm(q) > 0.1
)


def as_matrix(q) -> np.ndarray:
    return Rotation.from_quat(np.asarray(q)).as_matrix()


# The rounding error of x = (trace(R1^T R2) - 1) / 2 for float64 rotations is a few eps (up
# to 8 eps measured on 200,000 random rotations; bounded here by 16). Next to 1, arccos turns an
# error delta in x into sqrt(2 delta) radians, so one distance may be off by up to
# arccos(1 - 16 eps) = 4.8e-6 degrees; far from 0 and 180 the error is ~1e-14 degrees.
ARCCOS_RESOLUTION_DEG = float(np.rad2deg(np.arccos(1.0 - 16 * np.finfo(np.float64).eps)))


def test_arccos_resolution_bounds_the_error_at_zero():
    eps = np.finfo(np.float64).eps
    assert ARCCOS_RESOLUTION_DEG == pytest.approx(np.rad2deg(np.sqrt(32 * eps)), rel=1e-6)
    rng = np.random.default_rng(4)
    q = rng.uniform(-1.0, 1.0, size=(20_000, 4))
    r = Rotation.from_quat(q[np.linalg.norm(q, axis=1) > 0.1]).as_matrix()
    self_distance = metrics.geodesic_distance_deg(r, r)
    assert self_distance.max() <= ARCCOS_RESOLUTION_DEG
    assert self_distance.max() > 1e-6  # the resolution is real: d(R, R) is not always 0


@settings(max_examples=200, deadline=None)
@given(quaternions, quaternions, quaternions)
def test_geodesic_distance_is_a_metric(qa, qb, qc):
    a, b, c = as_matrix(qa), as_matrix(qb), as_matrix(qc)
    d_ab = metrics.geodesic_distance_deg(a, b)
    assert d_ab == metrics.geodesic_distance_deg(b, a)
    # Each of the three distances may be off by the arccos resolution.
    assert (metrics.geodesic_distance_deg(a, c)
            <= d_ab + metrics.geodesic_distance_deg(b, c) + 3 * ARCCOS_RESOLUTION_DEG)
    assert metrics.geodesic_distance_deg(a, a) <= ARCCOS_RESOLUTION_DEG


def test_chance_metrics_of_a_random_azimuth_are_theta_over_180():
    from mvkp_jax.metrics import chance_metrics
    rng = np.random.default_rng(0)
    gt = np.stack([rng.uniform(0, 360, 40), rng.uniform(-30, 40, 40),
                   rng.uniform(-20, 20, 40)], axis=1)
    m = chance_metrics(gt)
    assert m["acc_pi_6"] == pytest.approx(30 / 180, abs=1e-9)
    assert m["acc_pi_8"] == pytest.approx(22.5 / 180, abs=1e-9)
    assert m["acc_pi_12"] == pytest.approx(15 / 180, abs=1e-9)
    assert m["med_err"] == pytest.approx(90.0, abs=0.6)
