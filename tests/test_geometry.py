"""Tests pinning the pose convention of mvkp_jax.geometry (docs/method.md section 6)."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mvkp_jax import geometry

INTR = geometry.Intrinsics.centered(focal=500.0, width=224, height=160)

azimuths = st.floats(0.0, 360.0, exclude_max=True)
elevations = st.floats(-90.0, 90.0)
tilts = st.floats(-180.0, 180.0, exclude_min=True)


def circular_diff(a, b) -> np.ndarray:
    """Signed a - b wrapped into [-180, 180)."""
    return np.mod(np.asarray(a) - np.asarray(b) + 180.0, 360.0) - 180.0


# ------------------------------------------------------------------ camera placement


def test_camera_position_on_the_axes():
    np.testing.assert_allclose(geometry.camera_position(0.0, 0.0, 3.0), [3.0, 0.0, 0.0])
    np.testing.assert_allclose(geometry.camera_position(90.0, 0.0, 3.0), [0, 0, -3.0], atol=1e-12)
    np.testing.assert_allclose(geometry.camera_position(37.0, 90.0, 2.0), [0, 2.0, 0], atol=1e-12)
    # Azimuth 0 faces the front: the camera is on the +x side, where the front points.
    front = np.array([1.0, 0.0, 0.0])
    assert geometry.camera_position(0.0, 0.0, 1.0) @ front > 0


def test_origin_projects_to_principal_point_at_depth_distance():
    rng = np.random.default_rng(0)
    n = 50
    az, el = rng.uniform(0, 360, n), rng.uniform(-89, 89, n)
    tilt, dist = rng.uniform(-180, 180, n), rng.uniform(1, 5, n)
    uv, depth = geometry.project_points(np.zeros((n, 1, 3)), az, el, tilt, dist, INTR)
    np.testing.assert_allclose(uv[:, 0], np.tile([INTR.cx, INTR.cy], (n, 1)), atol=1e-9)
    np.testing.assert_allclose(depth[:, 0], dist, rtol=1e-12)


def test_azimuth_zero_left_and_up():
    # +z holds the keypoints named "left": the image's left in a frontal view; +y is up.
    pts = np.array([[0.0, 0.0, 0.3], [0.0, 0.3, 0.0], [0.0, 0.0, -0.3]])
    uv, _ = geometry.project_points(pts, 0.0, 0.0, 0.0, 3.0, INTR)
    assert uv[0, 0] < INTR.cx and uv[0, 1] == pytest.approx(INTR.cy)
    assert uv[1, 1] < INTR.cy and uv[1, 0] == pytest.approx(INTR.cx)
    assert uv[2, 0] > INTR.cx


def screen_angle_deg(uv: np.ndarray) -> np.ndarray:
    """Angle about the principal point, counter-clockwise as seen on screen (v points down)."""
    return np.rad2deg(np.arctan2(-(uv[..., 1] - INTR.cy), uv[..., 0] - INTR.cx))


@pytest.mark.parametrize("az, el", [(0.0, 0.0), (123.0, 25.0), (300.0, -40.0)])
def test_positive_tilt_turns_the_image_counter_clockwise(az, el):
    pts = np.random.default_rng(1).uniform(-0.5, 0.5, (20, 3))
    uv0, d0 = geometry.project_points(pts, az, el, 0.0, 3.0, INTR)
    uv20, d20 = geometry.project_points(pts, az, el, 20.0, 3.0, INTR)
    np.testing.assert_allclose(circular_diff(screen_angle_deg(uv20), screen_angle_deg(uv0)), 20.0)
    radius = np.linalg.norm(uv0 - [INTR.cx, INTR.cy], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(uv20 - [INTR.cx, INTR.cy], axis=-1), radius)
    np.testing.assert_allclose(d20, d0)


def test_camera_pose_agrees_with_project_points():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.5, 0.5, (30, 3))
    for az, el, tilt, dist in [(10.0, 20.0, 5.0, 3.0), (250.0, -30.0, -15.0, 2.0)]:
        world_to_cam = np.linalg.inv(geometry.camera_pose(az, el, tilt, dist))
        cam = (world_to_cam @ np.c_[pts, np.ones(len(pts))].T).T[:, :3]
        depth = -cam[:, 2]  # OpenGL camera looks along -z
        u = INTR.cx + INTR.focal * cam[:, 0] / depth
        v = INTR.cy - INTR.focal * cam[:, 1] / depth
        uv, d = geometry.project_points(pts, az, el, tilt, dist, INTR)
        np.testing.assert_allclose(uv, np.stack([u, v], -1), atol=1e-9)
        np.testing.assert_allclose(d, depth, atol=1e-12)


def test_camera_pose_batches():
    poses = geometry.camera_pose([0.0, 90.0], 0.0, 0.0, [3.0, 2.0])
    assert poses.shape == (2, 4, 4)
    np.testing.assert_allclose(poses[1, :3, 3], [0.0, 0.0, -2.0], atol=1e-12)
    np.testing.assert_allclose(poses[:, 3], [[0, 0, 0, 1.0]] * 2)


def test_shapenet_to_pascal_maps_the_camera_centre():
    rng = np.random.default_rng(3)
    a, e, d = rng.uniform(0, 360, 20), rng.uniform(-90, 90, 20), rng.uniform(1, 4, 20)
    ar, er = np.deg2rad(a), np.deg2rad(e)
    # Pascal3D+ (project_3d.m): C = d (cos e sin a, -cos e cos a, sin e).
    pascal_c = d[:, None] * np.stack(
        [np.cos(er) * np.sin(ar), -np.cos(er) * np.cos(ar), np.sin(er)], axis=-1
    )
    mapped = geometry.camera_position(a, e, d) @ geometry.SHAPENET_TO_PASCAL.T
    np.testing.assert_allclose(mapped, pascal_c, atol=1e-12)


def pascal3d_project(points_pascal, a, e, theta, d, focal, px, py):
    """Pascal3D+'s project_3d.m written out step by step (viewport M = 1)."""
    a, e, theta = np.deg2rad([a, e, theta])
    c = d * np.array([np.cos(e) * np.sin(a), -np.cos(e) * np.cos(a), np.sin(e)])
    a, e = -a, -(np.pi / 2 - e)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    r = rx @ rz
    p = np.diag([focal, focal, -1.0]) @ np.c_[r, -r @ c]
    x = p @ np.c_[points_pascal, np.ones(len(points_pascal))].T
    x = x[:2] / x[2]
    r2d = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    x = (r2d @ x).T
    x[:, 1] = -x[:, 1]
    return x + [px, py]


@pytest.mark.parametrize("az, el, tilt", [(0, 10, 0), (75, 30, 12), (200, -20, -8), (90, 0, 0)])
def test_projection_matches_pascal3d_code(az, el, tilt):
    pts = np.random.default_rng(4).uniform(-0.5, 0.5, (25, 3))
    pascal_pts = pts @ geometry.SHAPENET_TO_PASCAL.T
    ref = pascal3d_project(pascal_pts, az, el, tilt, 3.0, INTR.focal, INTR.cx, INTR.cy)
    uv, _ = geometry.project_points(pts, az, el, tilt, 3.0, INTR)
    np.testing.assert_allclose(uv, ref, atol=1e-9)


# ------------------------------------------------------------------ rotations <-> angles


@settings(max_examples=200, deadline=None)
@given(azimuths, elevations, tilts)
def test_angles_from_rotation_round_trip(a, e, t):
    rot = geometry.rotation_matrix(a, e, t)
    back = geometry.angles_from_rotation(rot)
    # Near the poles only azimuth + tilt is defined: compare rotations there.
    np.testing.assert_allclose(geometry.rotation_matrix(*back), rot, atol=1e-7)
    assert 0.0 <= back[0] < 360.0 and -90.0 <= back[1] <= 90.0 and -180.0 < back[2] <= 180.0
    if abs(e) < 89.0:
        assert abs(circular_diff(back[0], a)) < 1e-7
        assert back[1] == pytest.approx(e, abs=1e-7)
        assert abs(circular_diff(back[2], t)) < 1e-7


def test_rotation_is_orthonormal_and_batched():
    rot = geometry.rotation_matrix([0.0, 45.0, 300.0], [10.0, -5.0, 80.0], [0.0, 3.0, -20.0])
    assert rot.shape == (3, 3, 3)
    eye = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0)


def test_angles_from_rotation_azimuth_stays_below_360():
    # a = 360 gives sin(-2 pi) = +2.4e-16, so -c is a tiny negative and np.mod rounds it to 360.
    azimuth, _, _ = geometry.angles_from_rotation(geometry.rotation_matrix(360.0, 10.0, 0.0))
    assert 0.0 <= azimuth < 360.0


# ------------------------------------------------------------------ angle bins


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 720), st.floats(-180.0, 180.0), st.floats(-1000.0, 1000.0))
def test_circular_bins_round_trip_within_half_a_bin(n, low, angle):
    bins = geometry.AngleBins(n, low, low + 360.0, circular=True)
    idx = bins.encode(angle)
    assert 0 <= idx < n
    assert abs(circular_diff(bins.decode(idx), angle)) <= bins.width / 2 + 1e-9


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 400), st.floats(-179.0, 170.0), st.floats(1.0, 300.0), st.floats(0.0, 1.0))
def test_linear_bins_round_trip_within_half_a_bin(n, low, span, frac):
    # Ranges inside (-180, 180]; the others are test_linear_bins_outside_the_wrap_window.
    high = min(low + span, 180.0)
    bins = geometry.AngleBins(n, low, high, circular=False)
    angle = low + frac * (high - low)
    assume(angle < high)
    assert abs(bins.decode(bins.encode(angle)) - angle) <= bins.width / 2 + 1e-9


@pytest.mark.parametrize("counts", [(360, 90, 50), (360, 360, 360)])
@settings(max_examples=100, deadline=None)
@given(
    a=azimuths,
    e=st.floats(-45.0, 45.0, exclude_max=True),
    t=st.floats(-25.0, 25.0, exclude_max=True),
)
def test_pose_bins_round_trip(counts, a, e, t):
    pose_bins = geometry.make_pose_bins(counts)
    assert pose_bins.counts == counts
    for bins, angle in zip(pose_bins, (a, e, t)):
        idx = bins.encode(angle)
        assert 0 <= idx < bins.num_bins
        assert abs(circular_diff(bins.decode(idx), angle)) <= bins.width / 2 + 1e-9


def test_authors_bins_clip_and_wrap():
    pose_bins = geometry.make_pose_bins((360, 90, 50))
    assert [b.width for b in pose_bins] == [1.0, 1.0, 1.0]
    el, tilt = pose_bins.elevation, pose_bins.tilt
    np.testing.assert_array_equal(el.encode([-90.0, -45.0, 0.0, 44.9, 45.0, 89.0]),
                                  [0, 0, 45, 89, 89, 89])
    np.testing.assert_array_equal(tilt.encode([-40.0, -25.0, 24.5, 30.0]), [0, 0, 49, 49])
    # Tilt 350 is -10: wrapped before binning.
    assert tilt.encode(350.0) == tilt.encode(-10.0) == 15
    assert el.decode(0) == -44.5 and tilt.decode(49) == 24.5


@pytest.mark.parametrize("counts", [(360, 90, 50), (360, 360, 360)])
def test_azimuth_near_360_lands_in_the_last_bin(counts):
    az = geometry.make_pose_bins(counts).azimuth
    np.testing.assert_array_equal(az.encode([359.9, -0.1, 0.0, 360.0]), [359, 359, 0, 0])


def test_linear_bins_outside_the_wrap_window():
    # 250 lies inside [100, 300) but wrap_degrees sends it to -110, clipped into bin 0;
    # on [-180, 180) the angle -180 wraps to +180 and lands in the last bin instead of bin 0.
    assert geometry.AngleBins(200, 100.0, 300.0, circular=False).encode(250.0) == 150
    assert geometry.AngleBins(360, -180.0, 180.0, circular=False).encode(-180.0) == 0


def test_bad_bins_are_rejected():
    with pytest.raises(ValueError, match="num_bins"):
        geometry.AngleBins(0, 0.0, 360.0, circular=True)
    with pytest.raises(ValueError, match="360"):
        geometry.AngleBins(10, 0.0, 180.0, circular=True)
    with pytest.raises(ValueError, match="high > low"):
        geometry.AngleBins(10, 5.0, 5.0, circular=False)


# ------------------------------------------------------------------ input validation


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: geometry.rotation_matrix(np.nan, 0.0, 0.0), "azimuth"),
        (lambda: geometry.rotation_matrix(0.0, np.nan, 0.0), "elevation"),
        (lambda: geometry.rotation_matrix(0.0, 0.0, np.inf), "tilt"),
        (lambda: geometry.camera_position(0.0, 0.0, np.nan), "distance"),
        (lambda: geometry.project_points([[np.nan, 0, 0]], 0, 0, 0, 3, INTR), "points"),
        (lambda: geometry.make_pose_bins().azimuth.encode(np.nan), "angle"),
    ],
)
def test_non_finite_angles_raise_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()
