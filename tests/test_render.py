"""Tests for mvkp_jax.render: camera parity with geometry, exact depth, tilt sign, visibility."""

import cv2
import numpy as np
import pyrender
import pytest
import trimesh

from mvkp_jax import geometry, keypoints as kp, render, templates

SIZE = 128


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.
                                translation_matrix((lo + hi) / 2))


def chair_like():
    """Seat, four legs, backrest (ShapeNet frame: front +x, left +z) and its 10 keypoints."""
    parts = [box((-0.2, 0.0, -0.2), (0.2, 0.05, 0.2)),  # seat
             box((-0.2, 0.05, -0.2), (-0.16, 0.45, 0.2))]  # backrest
    for x in (0.16, -0.2):
        for z in (0.16, -0.2):
            parts.append(box((x, -0.4, z), (x + 0.04, 0.0, z + 0.04)))
    mesh = trimesh.util.concatenate(parts)
    f, b, L, R = 0.2, -0.16, 0.2, -0.2
    points = np.array([
        [f, -0.4, L], [f, -0.4, R], [-0.2, -0.4, R], [-0.2, -0.4, L],  # leg bottoms
        [f, 0.05, L], [f, 0.05, R], [b, 0.05, R], [b, 0.05, L],  # seat corners
        [b, 0.45, L], [b, 0.45, R],  # back top
    ])
    return mesh, points


@pytest.fixture(scope="module")
def renderer():
    with render.Renderer(SIZE, SIZE) as r:
        yield r


def _face_interior_vertices(mesh, margin):
    """Vertices of a subdivided box mesh lying at least ``margin`` inside a face."""
    lo, hi = mesh.bounds
    v = mesh.vertices
    on_face = np.isclose(v, lo) | np.isclose(v, hi)
    inner = (v > lo + margin) & (v < hi - margin)
    # On exactly one face, and inside it along the two other axes.
    keep = (on_face.sum(1) == 1) & ((inner | on_face).sum(1) == 3)
    return v[keep], on_face[keep]


def test_vertices_land_on_foreground_with_exact_depth(renderer):
    mesh = box((-0.3, -0.25, -0.2), (0.3, 0.35, 0.2)).subdivide().subdivide().subdivide()
    angles = (35.0, 25.0, 10.0)
    out = renderer.render(mesh, *angles)
    assert out.color.shape == (SIZE, SIZE, 3) and out.color.dtype == np.uint8
    assert out.depth.dtype == np.float32 and out.mask.dtype == bool
    pts, _ = _face_interior_vertices(mesh, 0.05)
    eye = geometry.camera_position(angles[0], angles[1], 3.0)
    lo, hi = mesh.bounds
    normals = np.where(np.isclose(pts, hi), 1.0, 0.0) - np.where(np.isclose(pts, lo), 1.0, 0.0)
    front = np.einsum("nd,nd->n", normals, eye - pts) > 0
    pix, depth = geometry.project_points(pts[front], *angles, 3.0, renderer.intrinsics)
    assert front.sum() > 50
    col, row = np.floor(pix).astype(int).T
    assert out.mask[row, col].all()
    # Bilinear depth at the exact projection (centres at +0.5) equals the projected depth.
    x, y = pix[:, 0] - 0.5, pix[:, 1] - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    d = out.depth.astype(np.float64)
    bil = ((1 - fx) * (1 - fy) * d[y0, x0] + fx * (1 - fy) * d[y0, x0 + 1]
           + (1 - fx) * fy * d[y0 + 1, x0] + fx * fy * d[y0 + 1, x0 + 1])
    np.testing.assert_allclose(bil, depth, atol=1e-3)


def test_principal_point_on_a_non_square_image():
    cube = box((-0.02, -0.02, -0.02), (0.02, 0.02, 0.02))
    cube.apply_translation((0.1, 0.3, -0.4))
    with render.Renderer(160, 96, focal=200.0) as r:
        for angles in [(0.0, 0.0, 0.0), (60.0, 20.0, 15.0), (200.0, -10.0, -20.0)]:
            out = r.render(cube, *angles)
            rows, cols = np.nonzero(out.mask)
            centroid = np.array([cols.mean() + 0.5, rows.mean() + 0.5])
            pix, _ = geometry.project_points(cube.vertices.mean(0, keepdims=True), *angles,
                                             3.0, r.intrinsics)
            np.testing.assert_allclose(centroid, pix[0], atol=0.3)


def _mask_angle(mask):
    """Principal-axis angle of a mask, degrees counter-clockwise on screen (y up)."""
    rows, cols = np.nonzero(mask)
    x, y = cols - cols.mean(), -(rows - rows.mean())
    return 0.5 * np.rad2deg(np.arctan2(2 * (x * y).mean(), (x * x).mean() - (y * y).mean()))


def test_positive_tilt_turns_the_object_counter_clockwise(renderer):
    bar = box((-0.05, -0.05, -0.45), (0.05, 0.05, 0.45))  # along z: horizontal at azimuth 0
    base = _mask_angle(renderer.render(bar, 0.0, 0.0, 0.0).mask)
    turned = _mask_angle(renderer.render(bar, 0.0, 0.0, 20.0).mask)
    assert abs(base) < 1.0
    assert turned - base == pytest.approx(20.0, abs=1.0)


def _ray_cast_visible(mesh, points, eye, eps=0.01):
    """Exact visibility by Moller-Trumbore ray casting: no triangle more than ``eps`` in front
    of the point (the same "on the surface" allowance as the depth test's ``tol``)."""
    tri = mesh.triangles  # (T, 3, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = points - eye  # (P, 3); the point is at ray parameter t = 1
    p = np.cross(d[:, None], e2[None])  # (P, T, 3)
    det = np.einsum("ptk,tk->pt", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = eye - tri[:, 0]  # (T, 3)
    u = np.einsum("ptk,tk->pt", p, s) * inv
    q = np.cross(s, e1)  # (T, 3)
    v = np.einsum("pk,tk->pt", d, q) * inv
    t = np.einsum("tk,tk->t", e2, q)[None] * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    dist = np.linalg.norm(d, axis=1)
    blocked = hit & (t < 1.0 - eps / dist[:, None])
    return ~blocked.any(axis=1)


def test_depth_visibility_agrees_with_ray_casting(renderer):
    mesh, points = chair_like()
    schema = kp.get_schema("chair")
    dense, _ = kp.densify(schema, points)
    rng = np.random.default_rng(0)
    agree = np.zeros(2)
    total = 0
    for angles in render.sample_random_views(rng, 16):
        out = renderer.render(mesh, *angles)
        pix, depth = geometry.project_points(dense, *angles, 3.0, renderer.intrinsics)
        exact = _ray_cast_visible(mesh, dense, geometry.camera_position(*angles[:2], 3.0))
        for k, slope in enumerate((True, False)):
            agree[k] += (kp.visible_by_depth(depth, pix, out.depth, slope=slope) == exact).sum()
        total += len(dense)
    assert agree[0] / total >= 0.95, agree / total
    assert agree[0] > agree[1]  # the slope term beats the plain 1-pixel test


def test_one_context_renders_many_views_without_growing(renderer):
    mesh, _ = chair_like()
    gl = renderer._gl
    first = renderer.render(mesh, 10.0, 10.0, 0.0)
    nodes = len(renderer._scene.nodes)
    pm = renderer._mesh_node.mesh
    for az in np.linspace(0, 360, 50):
        renderer.render(mesh, az, 10.0, 0.0)
    again = renderer.render(mesh, 10.0, 10.0, 0.0)
    assert renderer._gl is gl and renderer._mesh_node.mesh is pm
    assert len(renderer._scene.nodes) == nodes
    np.testing.assert_array_equal(first.color, again.color)
    np.testing.assert_array_equal(first.depth, again.depth)


def test_single_sample_depth_has_no_edge_blending():
    mesh = box((-0.3, -0.3, -0.3), (0.3, 0.3, 0.3))
    with render.Renderer(64, 64, msaa=True) as r:
        blended = r.render(mesh, 30.0, 20.0, 0.0).color
    with render.Renderer(64, 64) as r:
        exact = r.render(mesh, 30.0, 20.0, 0.0).color
    # Three flat-shaded faces (two triangles each, which may differ by one grey level) and
    # the background: at most 7 colours without MSAA; MSAA blends them along every edge.
    assert len(np.unique(exact.reshape(-1, 3), axis=0)) <= 7
    assert len(np.unique(blended.reshape(-1, 3), axis=0)) > 15


def test_render_view_crop_and_keypoints(renderer):
    mesh, points = chair_like()
    view = render.render_view(renderer, mesh, points, "chair", (30.0, 15.0, 5.0), 64)
    assert view.image.shape == (64, 64, 3) and view.image.dtype == np.uint8
    assert view.mask.shape == (64, 64) and view.angles.dtype == np.float32
    assert view.keypoints.shape == (10, 2) and view.keypoint_visible.shape == (10,)
    assert view.dense_keypoints.shape == (130, 2) and view.dense_visible.shape == (130,)
    # The long side of the alpha box fills the crop.
    rows, cols = np.nonzero(view.mask)
    assert max(rows.max() - rows.min(), cols.max() - cols.min()) + 1 >= 63
    # Visible keypoints sit on the object (within a pixel), and the sparse points are the
    # dense edge endpoints (edge 0 runs from keypoint 4 to keypoint 0).
    vis = view.keypoint_visible
    assert vis.sum() >= 6
    for x, y in view.keypoints[vis]:
        r0, c0 = int(y), int(x)
        assert view.mask[max(r0 - 1, 0):r0 + 2, max(c0 - 1, 0):c0 + 2].any()
    np.testing.assert_allclose(view.dense_keypoints[0], view.keypoints[4], atol=1e-4)
    np.testing.assert_allclose(view.dense_keypoints[9], view.keypoints[0], atol=1e-4)
    # Same angles, bigger crop: keypoints scale with the crop.
    big = render.render_view(renderer, mesh, points, "chair", (30.0, 15.0, 5.0), 128)
    np.testing.assert_allclose(big.keypoints, 2 * view.keypoints, atol=1e-3)
    np.testing.assert_array_equal(big.keypoint_visible, vis)


def test_errors(renderer):
    mesh, points = chair_like()
    with pytest.raises(ValueError, match="nan"):
        render.render_view(renderer, mesh, points, "chair", (np.nan, 0.0, 0.0), 32)
    with pytest.raises(ValueError, match="chair, sofa, bed, table"):
        render.render_view(renderer, mesh, points, "lamp", (0.0, 0.0, 0.0), 32)
    with pytest.raises(ValueError, match=r"\(10, 3\)"):
        render.render_view(renderer, mesh, points[:8], "chair", (0.0, 0.0, 0.0), 32)
    with pytest.raises(ValueError, match="not in view"):
        render.render_view(renderer, mesh, points, "chair", (0.0, 0.0, 0.0), 32, distance=0.01)
    with pytest.raises(TypeError, match="trimesh"):
        renderer.render("chair.obj", 0.0, 0.0, 0.0)


def test_sample_random_views_distribution():
    v = render.sample_random_views(np.random.default_rng(0), 20000)
    assert v.shape == (20000, 3)
    assert v[:, 0].min() >= 0 and v[:, 0].max() < 360
    assert abs(v[:, 0].mean() - 180) < 3 and abs(v[:, 0].std() - 360 / np.sqrt(12)) < 2
    assert abs(v[:, 1].mean() - 10) < 0.3 and abs(v[:, 1].std() - 10) < 0.3
    assert abs(v[:, 2].mean()) < 0.15 and abs(v[:, 2].std() - 5) < 0.15


def test_default_focal_keeps_a_unit_diagonal_object_in_frame(renderer):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    mask = renderer.render(sphere, 0.0, 0.0, 0.0).mask
    rows, cols = np.nonzero(mask)
    span = cols.max() - cols.min() + 1
    assert 0.85 * SIZE <= span <= 0.92 * SIZE
    assert not mask[0].any() and not mask[-1].any() and not mask[:, 0].any()


def test_lights_and_background(renderer):
    mesh, _ = chair_like()
    default = renderer.render(mesh, 40.0, 20.0, 0.0)
    red = renderer.render(mesh, 40.0, 20.0, 0.0, bg_color=(1.0, 0.0, 0.0))
    np.testing.assert_array_equal(red.mask, default.mask)
    assert (red.color[~red.mask] == [255, 0, 0]).all()
    np.testing.assert_array_equal(red.color[red.mask], default.color[default.mask])
    ambient_only = renderer.render(mesh, 40.0, 20.0, 0.0, lights=[])
    assert ambient_only.color[ambient_only.mask].mean() < default.color[default.mask].mean()
    side = np.eye(4)
    side[:3, :3] = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]
    lit = renderer.render(mesh, 40.0, 20.0, 0.0, lights=[(pyrender.DirectionalLight(
        intensity=5.0), side)])
    assert not np.array_equal(lit.color, default.color)
    np.testing.assert_array_equal(lit.depth, default.depth)
    # Per-call settings do not leak into the next call.
    renderer.render(mesh, 40.0, 20.0, 0.0, ambient=1.0, bg_color=(0.0, 1.0, 0.0))
    np.testing.assert_array_equal(renderer.render(mesh, 40.0, 20.0, 0.0).color, default.color)


def test_scene_renders_like_its_concatenation(renderer):
    a, b = box((-0.3, -0.3, -0.3), (0.0, 0.0, 0.0)), box((0.0, 0.0, 0.0), (0.2, 0.3, 0.1))
    scene = trimesh.Scene([a, b])
    as_scene = renderer.render(scene, 50.0, 20.0, 0.0)
    joined = renderer.render(trimesh.util.concatenate([a, b]), 50.0, 20.0, 0.0)
    np.testing.assert_array_equal(as_scene.mask, joined.mask)
    np.testing.assert_allclose(as_scene.depth, joined.depth, atol=1e-6)


def test_textured_obj_renders_with_baked_colours(renderer, tmp_path):
    (tmp_path / "images").mkdir()
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:, :4], tex[:, 4:] = (0, 0, 255), (0, 255, 0)  # BGR: red left, green right
    cv2.imwrite(str(tmp_path / "images" / "tex.png"), tex)
    (tmp_path / "model.mtl").write_text("newmtl t\nKd 1 1 1\nmap_Kd images/tex.png\n")
    (tmp_path / "model.obj").write_text(
        "mtllib model.mtl\nv 0 -0.3 -0.3\nv 0 -0.3 0.3\nv 0 0.3 0.3\nv 0 0.3 -0.3\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl t\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    mesh = templates.load_shapenet_model(tmp_path)
    out = renderer.render(mesh, 180.0, 0.0, 0.0, lights=[], ambient=1.0)  # faces -x
    rgb = out.color[out.mask].astype(int)
    assert out.mask.sum() > 100
    assert (rgb[:, 0] > rgb[:, 1] + 50).any() and (rgb[:, 1] > rgb[:, 0] + 50).any()


def test_set_focal_and_resident_meshes_match_fresh_renders():
    from mvkp_jax.shapes import get_family

    a = pyrender.Mesh.from_trimesh(get_family("chair").sample(np.random.default_rng(0)).mesh)
    b = pyrender.Mesh.from_trimesh(get_family("table").sample(np.random.default_rng(0)).mesh)
    view = (30.0, 15.0, 0.0)
    with render.Renderer(48, 48) as fresh:
        fresh.set_focal(70.0)
        want_a = fresh.render(a, *view).color
    with render.Renderer(48, 48, focal=70.0) as r:
        np.testing.assert_allclose(r.intrinsics.focal, fresh.intrinsics.focal)
        first = r.render(a, *view).color
        r.render(b, *view)  # a stays resident, hidden
        again = r.render(a, *view).color
        assert a.is_visible and b.is_visible  # callers' meshes are left visible
    with render.Renderer(48, 48, focal=70.0) as only_a:
        ref = only_a.render(a, *view).color
    np.testing.assert_array_equal(first, ref)
    np.testing.assert_array_equal(again, ref)
    np.testing.assert_array_equal(want_a, ref)
    with pytest.raises(ValueError, match="focal"):
        fresh_r = render.Renderer(8, 8)
        try:
            fresh_r.set_focal(-1.0)
        finally:
            fresh_r.close()
