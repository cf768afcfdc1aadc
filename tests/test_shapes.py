"""Procedural families: registry, template, geometry realism and keypoint semantics."""

import numpy as np
import pytest
import scipy.ndimage as ndi
import trimesh

from mvkp_jax import keypoints, templates
from mvkp_jax.shapes import FAMILIES, get_family, parts, template_instance

CATEGORIES = ("chair", "sofa", "table", "bed")
# Left/right keypoint pairs (left = +z) of each schema: right = left mirrored in z.
MIRROR = {
    "chair": [(0, 1), (3, 2), (4, 5), (7, 6), (8, 9)],
    "table": [(0, 3), (1, 2), (4, 7), (5, 6)],
    "sofa": [(i, i + 7) for i in range(7)],
    "bed": [(i, i + 5) for i in range(5)],
}


def point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Exact distance of points (P, 3) to the nearest of triangles (F, 3, 3): (P,).

    Ericson's closest-point-on-triangle regions, vectorised (trimesh's proximity needs rtree).
    """
    a, b, c = (triangles[None, :, i, :] for i in range(3))
    p = points[:, None, :]
    ab, ac = b - a, c - a
    d1, d2 = np.sum(ab * (p - a), -1), np.sum(ac * (p - a), -1)
    d3, d4 = np.sum(ab * (p - b), -1), np.sum(ac * (p - b), -1)
    d5, d6 = np.sum(ab * (p - c), -1), np.sum(ac * (p - c), -1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def safe(x):
        return np.where(np.abs(x) < 1e-30, 1e-30, x)

    s = safe(va + vb + vc)
    q = a + ab * (vb / s)[..., None] + ac * (vc / s)[..., None]
    regions = [  # (mask, point), later entries take precedence
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * np.clip(d1 / safe(d1 - d3), 0, 1)[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * np.clip(d2 / safe(d2 - d6), 0, 1)[..., None]),
        ((va <= 0) & (d4 >= d3) & (d5 >= d6),
         b + (c - b) * np.clip((d4 - d3) / safe(d4 - d3 + d5 - d6), 0, 1)[..., None]),
        ((d1 <= 0) & (d2 <= 0), a), ((d3 >= 0) & (d4 <= d3), b), ((d6 >= 0) & (d5 <= d6), c),
    ]
    for mask, point in regions:
        q = np.where(mask[..., None], np.broadcast_to(point, q.shape), q)
    return np.linalg.norm(q - p, axis=-1).min(axis=1)


def surface_components(mesh: trimesh.Trimesh, pitch: float = 0.01, seed: int = 0) -> int:
    """Number of 26-connected components of a voxelisation of the mesh surface."""
    pts, _ = trimesh.sample.sample_surface(mesh, 400_000, seed=seed)
    pts = np.concatenate([pts, mesh.vertices, mesh.triangles_center])
    idx = np.floor((pts - pts.min(0)) / pitch).astype(int)
    grid = np.zeros(idx.max(0) + 1, bool)
    grid[tuple(idx.T)] = True
    return ndi.label(grid, structure=np.ones((3, 3, 3)))[1]


@pytest.fixture(scope="module")
def instances():
    out = {}
    for cat in CATEGORIES:
        rng = np.random.default_rng(123)
        out[cat] = [get_family(cat).sample(rng) for _ in range(6)]
    return out


def test_point_triangle_distance_reference():
    box = trimesh.creation.box(extents=[1, 1, 1])
    pts = np.array([[0.5, 0.5, 0.5], [0, 0, 0], [1, 0, 0], [1, 1, 1], [0.2, 0.1, 2]])
    want = [0.0, 0.5, 0.5, np.sqrt(0.75), 1.5]
    np.testing.assert_allclose(point_triangle_distance(pts, box.triangles), want, atol=1e-12)


def test_registry_and_error():
    assert sorted(FAMILIES) == sorted(CATEGORIES)
    assert get_family("sofa").name == "sofa"
    with pytest.raises(ValueError, match="chair.*sofa|bed.*chair"):
        get_family("lamp")


def test_components_check_can_fail():
    a = parts.box([0, 0, 0], [0.2, 0.2, 0.2], [1, 0, 0, 1])
    b = parts.box([0.3, 0, 0], [0.5, 0.2, 0.2], [1, 0, 0, 1])
    touching = parts.box([0.2, 0, 0], [0.3, 0.1, 0.1], [1, 0, 0, 1])
    assert surface_components(parts.combine([a, b])) == 2
    assert surface_components(parts.combine([a, b, touching])) == 1


def test_rounded_point_lies_on_rounded_box():
    lo, hi, r = np.array([0.0, 0.0, 0.0]), np.array([0.4, 0.2, 0.3]), 0.05
    mesh = parts.rounded_box(lo, hi, r, [1, 1, 1, 1], subdivisions=4)
    corners = np.array([[0.4, 0.2, 0.3], [0.0, 0.0, 0.0], [0.2, 0.2, 0.15]])
    got = parts.rounded_point(lo, hi, r, corners)
    # The corner moves inward along the diagonal by r * (sqrt(3) - 1); a face centre stays.
    np.testing.assert_allclose(np.linalg.norm(got[0] - corners[0]), r * (np.sqrt(3) - 1))
    np.testing.assert_allclose(got[2], corners[2])
    assert point_triangle_distance(got, mesh.triangles).max() < 2e-3


@pytest.mark.parametrize("category", CATEGORIES)
def test_normalised_connected_and_keypoints_on_surface(instances, category):
    schema = keypoints.get_schema(category)
    for inst in instances[category][:3]:
        lo, hi = inst.mesh.bounds
        np.testing.assert_allclose(np.linalg.norm(hi - lo), 1.0, atol=1e-9)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert inst.keypoints.shape == (schema.num_keypoints, 3)
        dist = point_triangle_distance(inst.keypoints, inst.mesh.triangles)
        assert dist.max() < 0.01, (category, dist.round(4), inst.params)  # absent ones too
        assert np.all(inst.keypoints >= lo - 1e-9) and np.all(inst.keypoints <= hi + 1e-9)
    for inst in instances[category][:2]:
        assert surface_components(inst.mesh) == 1, inst.params


@pytest.mark.parametrize("category", CATEGORIES)
def test_left_right_mirror(instances, category):
    for inst in instances[category]:
        k = inst.keypoints
        # A sectional's chaise side has its front points further forward (sofa.py).
        front = (1, 3, 5) if inst.params.get("layout") == "sectional" else ()
        for left, right in MIRROR[category]:
            assert k[left, 2] > 0 > k[right, 2]
            axes = [1, 2] if left in front else [0, 1, 2]
            np.testing.assert_allclose(k[right, axes], (k[left] * [1, 1, -1])[axes], atol=1e-9)


def test_chair_keypoint_order(instances):
    for inst in instances["chair"]:
        k = inst.keypoints
        feet, seat, back = k[0:4], k[4:8], k[8:10]
        # Feet: lowest points; kp 0 the most +x and +z foot; order FL, FR, BR, BL.
        assert np.argmax(feet[:, 0] + feet[:, 2]) == 0
        np.testing.assert_array_equal(np.sign(feet[:, [0, 2]]), [[1, 1], [1, -1], [-1, -1],
                                                                 [-1, 1]])
        assert np.allclose(feet[:, 1], k[:, 1].min())
        np.testing.assert_array_equal(np.sign(seat[:, [0, 2]]), np.sign(feet[:, [0, 2]]))
        assert seat[:, 1].min() > feet[:, 1].max()
        if inst.absent:  # no back: the back corners sit on the seat's back corners
            assert inst.absent == (8, 9)
            np.testing.assert_array_equal(back, seat[[3, 2]])
        else:
            assert back[:, 1].min() > seat[:, 1].max()
        assert back[:, 0].max() < seat[:, 0].mean()  # the back is at the back


def test_table_keypoint_order(instances):
    for inst in instances["table"]:
        k = inst.keypoints
        signs = [[1, 1], [-1, 1], [-1, -1], [1, -1]]
        np.testing.assert_array_equal(np.sign(k[:4, [0, 2]]), signs)
        np.testing.assert_array_equal(np.sign(k[4:, [0, 2]]), signs)
        np.testing.assert_allclose(k[:4, 1], inst.mesh.bounds[1, 1], atol=1e-9)
        np.testing.assert_allclose(k[4:, 1], inst.mesh.bounds[0, 1], atol=1e-9)


def test_sofa_keypoint_order(instances):
    for inst in instances["sofa"]:
        k = inst.keypoints
        assert k[0, 0] < 0 < k[1, 0] and np.isclose(k[0, 1], k[1, 1])  # back/front bottom
        assert np.isclose(k[0, 1], inst.mesh.bounds[0, 1])
        assert k[2, 0] < k[3, 0] and k[2, 1] > k[0, 1]  # seat back/front, above the floor
        assert k[4, 0] < k[5, 0]  # arm back/front
        assert k[6, 1] == k[:, 1].max()  # back top
        assert k[6, 1] > max(k[4, 1], k[5, 1])
        if inst.params["arm_style"] != "none":  # armless: arm points on the base's top
            assert min(k[4, 1], k[5, 1]) > k[2, 1]


def test_bed_keypoint_order(instances):
    for inst in instances["bed"]:
        k = inst.keypoints
        assert k[0, 0] < 0 < k[1, 0]  # frame back/front
        np.testing.assert_allclose(k[[0, 1], 1], inst.mesh.bounds[0, 1], atol=1e-9)
        assert k[2, 0] < k[3, 0] and k[2, 1] > k[0, 1]  # mattress back/front above the floor
        assert k[4, 1] > k[2, 1] and k[4, 0] < k[2, 0]  # headboard top: high, at the back


@pytest.mark.parametrize("category", CATEGORIES)
def test_instances_differ(instances, category):
    kps = np.stack([i.keypoints for i in instances[category]])
    diff = np.linalg.norm(kps[:, None] - kps[None], axis=-1).mean(-1)
    off = diff[~np.eye(len(kps), dtype=bool)]
    assert off.min() > 0.02, off.min()


@pytest.mark.parametrize("category", CATEGORIES)
def test_template_deterministic_and_not_random(category):
    a, b = template_instance(category), template_instance(category)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    np.testing.assert_array_equal(a.mesh.visual.vertex_colors, b.mesh.visual.vertex_colors)
    anchors = templates.load_anchors(templates.anchors_path(category), category)
    # Same layout and rough proportions as the authors' ShapeNet template.
    assert np.linalg.norm(a.keypoints - anchors, axis=1).mean() < 0.06


def test_sampling_is_seeded():
    fam = get_family("chair")
    p1 = fam.sample_params(np.random.default_rng(7))
    p2 = fam.sample_params(np.random.default_rng(7))
    assert p1 == p2
    np.testing.assert_array_equal(fam.build(p1).keypoints, fam.build(p2).keypoints)


def test_renders_as_one_blob():
    cv2 = pytest.importorskip("cv2")
    from mvkp_jax.render import Renderer

    views = [(30.0, 15.0, 0.0), (135.0, 5.0, 0.0), (250.0, 25.0, 5.0)]
    with Renderer(128, 128, smooth=True) as renderer:
        for cat in CATEGORIES:
            inst = get_family(cat).sample(np.random.default_rng(11))
            for view in views:
                mask = renderer.render(inst.mesh, *view).mask.astype(np.uint8)
                n, _ = cv2.connectedComponents(mask, connectivity=8)
                assert n == 2, (cat, view)  # background + one object


def test_contact_sheet(tmp_path):
    cv2 = pytest.importorskip("cv2")
    from mvkp_jax.shapes.preview import contact_sheet

    path = contact_sheet("table", 4, tmp_path / "sheet.png", tile=48)
    img = cv2.imread(str(path))
    assert img.shape == (96, 96, 3)
    assert (img < 250).any()  # something was drawn on the white background


def _styled(category: str, style: str, seed: int):
    """An instance of ``style`` of ``category`` sampled from a fixed seed."""
    family = get_family(category)
    rng = np.random.default_rng([seed, 99])
    held = style in family.held_out_styles
    for _ in range(500):
        p = family.sample_params(rng, held_out=held)
        if family.style_of(p) == style:
            return family.build(p)
    raise AssertionError(f"{category} style {style!r} not drawn in 500 samples")


STYLE_CASES = [(c, s) for c in CATEGORIES for s in get_family(c).styles]


def check_keypoints_on_rendered_object(inst, renderer) -> None:
    """``inst``'s keypoints lie on the mesh and project onto the rendered object: every
    existing keypoint passes the depth test in some of 8 views, and a keypoint that passes
    it projects onto the object mask (or the pixel next to it)."""
    from mvkp_jax import geometry

    schema = keypoints.get_schema(inst.category)
    views = [(az, 25.0, 0.0) for az in np.arange(8) * 45.0 + 10.0]
    exists = inst.keypoint_exists()
    assert inst.keypoints.shape == (schema.num_keypoints, 3)
    dist = point_triangle_distance(inst.keypoints, inst.mesh.triangles)
    assert dist.max() < 0.01, (inst.params, dist.round(4))
    seen = np.zeros(schema.num_keypoints, bool)
    for view in views:
        out = renderer.render(inst.mesh, *view, 3.0)
        pix, depth = geometry.project_points(inst.keypoints, *view, 3.0, renderer.intrinsics)
        vis = keypoints.visible_by_depth(depth, pix, out.depth, tol=0.03)
        col, row = np.floor(pix[vis]).astype(int).T
        # Keypoints sit on silhouette corners: allow the pixel next to the mask.
        assert ndi.binary_dilation(out.mask, np.ones((3, 3)))[row, col].all()
        seen |= vis
    assert seen[exists].all(), (inst.params, np.flatnonzero(~seen & exists))


@pytest.mark.parametrize("category,style", STYLE_CASES)
def test_every_style_keypoints_on_rendered_object(category, style):
    """Each style's keypoints project onto the rendered object
    (``check_keypoints_on_rendered_object``); the style is one connected object."""
    from mvkp_jax.render import Renderer

    with Renderer(96, 96, smooth=True) as renderer:
        for seed in (0, 1):
            inst = _styled(category, style, seed)
            check_keypoints_on_rendered_object(inst, renderer)
    assert surface_components(inst.mesh) == 1, inst.params


@pytest.mark.parametrize("category", CATEGORIES)
def test_held_out_styles_are_sampled_apart(category):
    family = get_family(category)
    assert family.held_out_styles and set(family.held_out_styles) < set(family.styles)
    assert not family.is_held_out(family.template_params)
    rng = np.random.default_rng(0)
    inside = {family.style_of(family.sample_params(rng, held_out=False)) for _ in range(60)}
    outside = {family.style_of(family.sample_params(rng, held_out=True)) for _ in range(60)}
    assert inside == set(family.styles) - set(family.held_out_styles)
    assert outside == set(family.held_out_styles)
    anything = {family.style_of(family.sample_params(rng)) for _ in range(200)}
    assert anything == set(family.styles)


def test_style_pick_reference():
    from mvkp_jax.shapes import styles

    names, w = ["a", "b", "c"], [0.5, 0.3, 0.2]
    draws = [styles.pick(np.random.default_rng(i), names, w) for i in range(20)]
    ref = [str(np.random.default_rng(i).choice(names, p=w)) for i in range(20)]
    assert draws == ref  # held_out=None is exactly numpy's weighted choice
    rng = np.random.default_rng(1)
    got = [styles.pick(rng, names, w, ["b"], True) for _ in range(10)]
    assert got == ["b"] * 10
    with pytest.raises(ValueError, match="not among"):
        styles.pick(rng, names, w, ["d"], False)


def test_five_star_base_feet_are_the_diagonal_casters():
    inst = _styled("chair", "office", 0)
    feet = inst.keypoints[:4, [0, 2]]
    # Four of five spokes 72 degrees apart on one circle: around the footprint, three
    # neighbours are a 72-degree chord apart and one pair (the fifth spoke's) a 144-degree
    # chord: ratio sin 72 / sin 36 (the golden ratio). Translation-invariant, as the mesh
    # is centred on its bounding box.
    ring = feet[[0, 1, 2, 3]]  # FL, FR, BR, BL go round the footprint
    chords = np.sort(np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1))
    np.testing.assert_allclose(chords[:3], chords[0], rtol=1e-9)
    np.testing.assert_allclose(chords[3] / chords[0], np.sin(np.radians(72)) /
                               np.sin(np.radians(36)), rtol=1e-9)


def test_backless_styles_mark_back_corners_absent():
    stools = [_styled("chair", "stool", seed) for seed in range(8)]
    assert {s.params["has_back"] for s in stools} == {True, False}
    assert all(s.absent == (() if s.params["has_back"] else (8, 9)) for s in stools)
    stool = next(s for s in stools if s.absent)
    np.testing.assert_array_equal(stool.keypoint_exists(), np.arange(10) < 8)
    assert template_instance("chair").absent == ()
