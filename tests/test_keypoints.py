"""Tests for mvkp_jax.keypoints (schemas, densify, pruning, depth visibility) and templates."""

import numpy as np
import pytest
import trimesh
from matplotlib.path import Path as MplPath

from mvkp_jax import geometry, keypoints as kp, templates

COUNTS = {"chair": (10, 130), "sofa": (14, 240), "bed": (10, 200), "table": (8, 100)}
INTR = geometry.Intrinsics.centered(500.0, 256, 256)


def anchors(category):
    return templates.load_anchors(templates.anchors_path(category), category)


def project(points, az, el, tilt=0.0):
    return geometry.project_points(points, az, el, tilt, 3.0, INTR)


# ------------------------------------------------------------------ schemas


@pytest.mark.parametrize("category", kp.CATEGORIES)
def test_schema_counts(category):
    s = kp.get_schema(category)
    assert (s.num_keypoints, s.num_dense) == COUNTS[category]
    assert len(set(s.names)) == s.num_keypoints
    flat = np.asarray(s.edges).ravel()
    assert flat.min() >= 0 and flat.max() < s.num_extended
    assert kp.SYNSETS[category] == kp.TEMPLATE_MODELS[category][0]
    for pair in s.floor_edges + s.behind_back_edges:
        s.edge_index(pair)  # every pruning edge is a skeleton edge


def test_unknown_category_lists_valid_ones():
    with pytest.raises(ValueError, match="chair, sofa, bed, table"):
        kp.get_schema("lamp")


def test_midpoint_values_and_order():
    s = kp.get_schema("bed")
    pts = np.random.default_rng(0).normal(size=(2, 10, 3))
    ext = kp.extend_with_midpoints(s, pts)
    assert ext.shape == (2, 17, 3)
    np.testing.assert_array_equal(ext[:, :10], pts)
    np.testing.assert_allclose(ext[:, 10], (pts[:, 3] + pts[:, 8]) / 2)  # mid(3, 8)
    np.testing.assert_allclose(ext[:, 16], (pts[:, 5] + pts[:, 6]) / 2)  # mid(5, 6)
    with pytest.raises(ValueError, match=r"\(\.\.\., 10, D\)"):
        kp.extend_with_midpoints(s, pts[:, :9])


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("category", kp.CATEGORIES)
def test_densify_endpoints_and_segments(category, dim):
    s = kp.get_schema(category)
    pts = np.random.default_rng(1).uniform(-1, 1, size=(s.num_keypoints, dim))
    dense, vis = kp.densify(s, pts)
    assert dense.shape == (s.num_dense, dim) and vis is None
    ext = kp.extend_with_midpoints(s, pts)
    for k, (a, b) in enumerate(s.edges):
        seg = dense[10 * k : 10 * k + 10]
        np.testing.assert_allclose(seg[0], ext[a], atol=1e-12)
        np.testing.assert_allclose(seg[9], ext[b], atol=1e-12)
        # Every point equals a + t (b - a) with t = j / 9.
        t = np.arange(10) / 9.0
        np.testing.assert_allclose(seg, ext[a] + t[:, None] * (ext[b] - ext[a]), atol=1e-12)


def test_densify_batched_and_visibility_rules():
    s = kp.get_schema("chair")
    pts = np.random.default_rng(2).normal(size=(3, 10, 2))
    vis = np.ones((3, 10), bool)
    vis[1, 5] = False  # breaks edges touching 5 and the midpoints mid(4,5) = 10, mid(5,6) = 11
    dense, dvis = kp.densify(s, pts, vis)
    assert dense.shape == (3, 130, 2) and dvis.shape == (3, 130)
    np.testing.assert_allclose(dense[1], kp.densify(s, pts[1])[0])
    assert dvis[0].all() and dvis[2].all()
    broken = {k for k, (a, b) in enumerate(s.edges) if {a, b} & {5, 10, 11}}
    expected = np.array([k not in broken for k in range(13)]).repeat(10)
    np.testing.assert_array_equal(dvis[1], expected)


# ------------------------------------------------------------------ shipped anchors


@pytest.mark.parametrize("category", kp.CATEGORIES)
def test_shipped_anchors_load(category):
    a = anchors(category)
    assert a.shape == (COUNTS[category][0], 3) and np.isfinite(a).all()
    # ShapeNet frame, centred with diagonal ~1: every point within the unit-diagonal box.
    assert np.abs(a).max() < 0.6


def test_second_sofa_file_ships_too():
    path = templates.ASSET_DIR / "04256520" / "2bb1b5865455b2b814513156cf2b8d0d" / "anchors.txt"
    assert templates.load_anchors(path, "sofa").shape == (14, 3)


def test_chair_anchor_semantics():
    a = anchors("chair")
    # 0 = leg_lower_left: front (+x), left (+z), bottom (min y).
    assert a[0, 0] == a[:, 0].max() and a[0, 2] == a[:, 2].max() and a[0, 1] == a[:, 1].min()
    assert a[1, 2] < 0 < a[0, 2]  # leg_lower_right is on the -z side
    assert a[2, 0] < 0 and a[3, 0] < 0  # "upper" legs are at the back
    assert a[8, 1] == a[:, 1].max()  # back_upper_left is the top


def test_table_anchor_semantics():
    a = anchors("table")
    assert np.all(a[:4, 1] > a[4:, 1])  # top above legs
    assert a[0, 0] > 0 and a[0, 2] > 0  # top_lower_left: front-left
    assert a[1, 0] < 0 and a[1, 2] > 0  # top_upper_left: back-left


def _facing(quad3d, up_axis, eye):
    """Cosine between a 3D face's normal (oriented to +up_axis) and the direction to eye."""
    n = np.cross(quad3d[2] - quad3d[0], quad3d[3] - quad3d[1])
    n *= np.sign(n[up_axis])
    to_eye = eye - quad3d.mean(0)
    return n @ to_eye / np.linalg.norm(n) / np.linalg.norm(to_eye)


@pytest.mark.parametrize("category", kp.CATEGORIES)
def test_face_sign_constants_match_anchors(category):
    # Which side of the seat (normal +y) and backrest (normal +x) faces the camera, from 3D,
    # must agree with the sign of the projected face's image area.
    s = kp.get_schema(category)
    ext3d = kp.extend_with_midpoints(s, anchors(category))
    faces = [(s.seat_quad, 1, kp.SEAT_TOP_SIGN), (s.back_quad, 0, kp.BACK_FRONT_SIGN)]
    checked = 0
    for az in np.arange(0.0, 360.0, 20.0):
        for el in (-30.0, 10.0, 30.0):
            eye = geometry.camera_position(az, el, 3.0)
            ext = kp.extend_with_midpoints(s, project(anchors(category), az, el)[0])
            for quad, axis, sign in faces:
                if quad is None:
                    continue
                cos = _facing(ext3d[list(quad)], axis, eye)
                if abs(cos) > 0.1:
                    assert (kp.signed_area(ext[list(quad)]) * sign > 0) == (cos > 0), (az, el)
                    checked += 1
    assert checked > 50


# ------------------------------------------------------------------ pruning


def _prune(category, az, el, sparse_valid=None):
    s = kp.get_schema(category)
    xy = project(anchors(category), az, el)[0]
    valid = np.ones(s.num_keypoints, bool) if sparse_valid is None else sparse_valid
    dense, dvalid = kp.densify(s, xy, valid)
    return s, xy, dense, dvalid, kp.prune_real_points(s, dense, dvalid, xy, valid)


def _inside_depth(polygon, pts):
    """Distance of pts (P, 2) inside polygon (K, 2) to its boundary; negative outside."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pkd,kd->pk", pts[:, None] - a, ab) / (ab**2).sum(1), 0, 1)
    dist = np.linalg.norm(pts[:, None] - (a + t[..., None] * ab), axis=-1).min(1)
    return np.where(MplPath(polygon).contains_points(pts), dist, -dist)


def _edge_points(s, pairs):
    return np.concatenate([np.arange(10) + 10 * s.edge_index(p) for p in pairs])


def test_seat_from_above_hides_legs_inside_it():
    s, xy, dense, dvalid, keep = _prune("chair", 30.0, 30.0)
    seat = kp.extend_with_midpoints(s, xy)[list(s.seat_quad)]
    legs = _edge_points(s, s.floor_edges)
    depth = _inside_depth(seat, dense[legs])
    inside, outside = depth > 1.5, depth < 0.5
    assert inside.sum() >= 5  # the back legs pass under the seat in this view
    assert not keep[legs[inside]].any() and keep[legs[outside]].all()
    others = np.setdiff1d(np.arange(s.num_dense), legs)
    assert keep[others].all()  # the seat rule touches only leg edges; back is behind


def test_seat_from_below_hides_nothing():
    _, _, _, dvalid, keep = _prune("chair", 30.0, -30.0)
    np.testing.assert_array_equal(keep, dvalid)


def test_backrest_from_behind_hides_the_seat():
    s, xy, dense, _, keep = _prune("chair", 160.0, 15.0)
    back = kp.extend_with_midpoints(s, xy)[list(s.back_quad)]
    hidden = _edge_points(s, s.behind_back_edges)
    inside = _inside_depth(back, dense[hidden]) > 1.5
    assert inside.sum() >= 10
    assert not keep[hidden[inside]].any()
    # From the front, nothing is behind the backrest and the seat is seen from above.
    s, xy, dense, _, keep = _prune("chair", 20.0, -5.0)
    assert keep[_edge_points(s, s.behind_back_edges)].all()


def test_unannotated_face_prunes_nothing():
    valid = np.ones(10, bool)
    valid[[6, 8]] = False  # a seat corner and a back corner
    _, _, _, dvalid, keep = _prune("chair", 30.0, 30.0, valid)
    np.testing.assert_array_equal(keep, dvalid)


# ------------------------------------------------------------------ depth visibility


def test_visible_by_depth_hand_cases():
    depth = np.zeros((4, 5), np.float32)
    depth[1:3, 1:4] = 2.0
    pix = np.array([
        [1.5, 1.5],  # on the surface
        [1.5, 1.5],  # 5 cm behind it
        [0.5, 0.5],  # background pixel: nothing in front
        [5.2, 1.0],  # right of the image
        [-0.1, 1.0],  # left of the image
        [1.5, 1.5],  # behind the camera
        [np.nan, 1.5],  # not projected
    ])
    z = np.array([2.0, 2.05, 7.0, 1.0, 1.0, -1.0, 2.0])
    expected = [1, 0, 1, 0, 0, 0, 0]
    for slope in (True, False):
        np.testing.assert_array_equal(kp.visible_by_depth(z, pix, depth, slope=slope), expected)
    np.testing.assert_array_equal(kp.visible_by_depth(z, pix, depth, tol=0.06),
                                  [1, 1, 1, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="pixels"):
        kp.visible_by_depth(z, pix[:3], depth)


def test_visible_by_depth_follows_the_local_slope():
    # A ramp 2 + 0.05 * column (depth sampled at pixel centres), then a 0.5 jump at col 5.
    depth = np.tile(2.0 + 0.05 * np.arange(8), (3, 1))
    depth[:, 5:] += 0.5
    # In pixel 3 (centre 3.5, buffer 2.15): at u = 3.9 the ramp is at 2.17, at u = 3.1 at 2.13.
    pix = np.array([[3.9, 1.5], [3.1, 1.5], [4.9, 1.5]])
    z = np.array([2.175, 2.145, 2.215])
    # Pixel 4 (buffer 2.2) lies next to the jump: its slope comes from the left side only,
    # so at u = 4.9 the surface is 2.22 and z = 2.215 is in front.
    np.testing.assert_array_equal(kp.visible_by_depth(z, pix, depth), [1, 0, 1])
    np.testing.assert_array_equal(kp.visible_by_depth(z, pix, depth, slope=False), [0, 1, 0])
    # Counting the jump as surface (central slope (2.75 - 2.15) / 2) would put the surface
    # at 2.2 + 0.3 * 0.4 = 2.32 there.
    z2 = np.array([2.325])
    assert not kp.visible_by_depth(z2, pix[2:], depth)[0]
    assert kp.visible_by_depth(z2, pix[2:], depth, max_step=1.0)[0]


# ------------------------------------------------------------------ templates


def test_anchor_file_errors(tmp_path):
    missing = tmp_path / "nope" / "anchors.txt"
    with pytest.raises(FileNotFoundError, match="nope"):
        templates.load_anchors(missing)
    short = tmp_path / "short.txt"
    short.write_text("0 0 0\n" * 9)
    with pytest.raises(ValueError, match=r"short\.txt.*needs 10.*got 9"):
        templates.load_anchors(short, "chair")
    bad = tmp_path / "bad.txt"
    bad.write_text("0 0 0\n1 nan 2\n")
    with pytest.raises(ValueError, match=r"bad\.txt:2"):
        templates.load_anchors(bad)
    bad.write_text("0 0 0\n\n1 2 three\n")
    with pytest.raises(ValueError, match=r"bad\.txt:3.*three"):
        templates.load_anchors(bad)
    bad.write_text("0 0\n")
    with pytest.raises(ValueError, match=r"bad\.txt:1"):
        templates.load_anchors(bad)
    with pytest.raises(ValueError, match="valid"):
        templates.anchors_path("lamp")


OBJ = """mtllib model.mtl
o seat
v 0 0 0
v 1 0 0
v 1 0 1
v 0 0 1
usemtl red
f 1 2 3
f 1 3 4
o back
v 0 0 0
v 0 2 0
v 0 2 1
usemtl blue
f 5 6 7
"""
MTL = "newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 1\n"


def _write_model(directory):
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "model.obj").write_text(OBJ)
    (directory / "model.mtl").write_text(MTL)
    return directory


def test_load_shapenet_model_concatenates_parts(tmp_path):
    mesh = templates.load_shapenet_model(_write_model(tmp_path / "m"))
    assert isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) == 3
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [1, 2, 1]])  # no re-orientation
    norm = templates.load_shapenet_model(tmp_path / "m" / "model.obj", normalize=True)
    np.testing.assert_allclose(norm.bounds.mean(0), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.ptp(norm.bounds, axis=0)), 1.0)


def test_load_shapenet_model_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="model.obj"):
        templates.load_shapenet_model(tmp_path)
    (tmp_path / "model.obj").write_text("v 1 2\nf 1 2 3\n")
    with pytest.raises(ValueError, match="model.obj"):
        templates.load_shapenet_model(tmp_path)


def test_load_template_moves_anchors_with_normalisation(tmp_path):
    synset, model_id = kp.TEMPLATE_MODELS["chair"]
    _write_model(tmp_path / synset / model_id)
    raw = templates.load_template("chair", tmp_path)
    np.testing.assert_array_equal(raw.keypoints, anchors("chair"))
    norm = templates.load_template("chair", tmp_path, normalize=True)
    centre, scale = np.array([0.5, 1.0, 0.5]), 1.0 / np.sqrt(6.0)
    np.testing.assert_allclose(norm.keypoints, (anchors("chair") - centre) * scale)
    with pytest.raises(ValueError, match=r"\(10, 3\)"):
        templates.Template("chair", raw.mesh, np.zeros((8, 3)))
