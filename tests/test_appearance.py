"""Appearance of the synthetic images: per-part textures and their coordinates, the part-id
and back-projection passes, contact shadow, lights, photographs, the appearance-shift split."""

import dataclasses
import json

import numpy as np
import pytest

from mvkp_jax import geometry, render
from mvkp_jax.data import backgrounds, scene, synthetic
from mvkp_jax.shapes import get_family, textures
from tests.test_shapes import CATEGORIES, point_triangle_distance

VIEW = np.array([40.0, 20.0, 0.0])


@pytest.mark.parametrize("category", CATEGORIES)
def test_texture_coordinates_exist_for_every_part(category):
    family = get_family(category)
    for style in family.styles:
        rng = np.random.default_rng(0)
        p = family.sample_params(rng, held_out=style in family.held_out_styles)
        while family.style_of(p) != style:
            p = family.sample_params(rng, held_out=style in family.held_out_styles)
        inst = family.build(p)
        for shifted in (False, True):
            apps = textures.sample_appearance(np.random.default_rng(1), inst.parts, shifted)
            assert len(apps) == len(inst.parts)
            for app, part in zip(apps, inst.parts):
                assert app.kind in (textures.SHIFTED_KINDS if shifted else textures.KINDS)
                np.testing.assert_allclose(app.axes @ app.axes.T, np.eye(3), atol=1e-9)
                t = app.coords(part.vertices)
                np.testing.assert_allclose(t.mean(axis=0), 0.0, atol=1e-9)
                spread = t.var(axis=0)
                assert spread[0] >= spread[1] - 1e-12 >= spread[2] - 2e-12  # longest first
                for pixel in (0.002, 0.02):
                    f = textures.albedo_factor(app, part.vertices, pixel)
                    assert f.shape == (len(part.vertices), 3)
                    assert np.isfinite(f).all() and (f > 0).all()


def test_fine_patterns_fade_instead_of_aliasing():
    part = get_family("table").sample(np.random.default_rng(0)).parts[0]
    app = textures.sample_appearance(np.random.default_rng(0), [part])[0]
    app = dataclasses.replace(app, kind="wood")
    pts = part.vertices
    coarse = textures.albedo_factor(app, pts, pixel=1.0)  # every pattern finer than a pixel
    np.testing.assert_allclose(coarse, 1.0)
    assert textures.albedo_factor(app, pts, pixel=1e-4).std() > 0.01


def test_backproject_inverts_projection():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, (50, 3))
    intr = geometry.Intrinsics.centered(300.0, 128, 96)
    pix, depth = geometry.project_points(pts, *VIEW, 3.0, intr)
    back = render.backproject(depth, pix[:, 1] - 0.5, pix[:, 0] - 0.5, VIEW, 3.0, intr)
    np.testing.assert_allclose(back, pts, atol=1e-9)


def test_part_ids_and_backprojected_points_lie_on_their_part():
    inst = get_family("chair").sample(np.random.default_rng(3), held_out=False)
    with render.Renderer(96, 96, smooth=True) as r:
        out = r.render(render.part_id_mesh(list(inst.parts)), *VIEW, 3.0, flat=True)
        ids = render.decode_part_ids(out.color)
        rows, cols = np.nonzero(out.mask)
        assert (ids[~out.mask] == -1).all() and (ids[rows, cols] >= 0).all()
        assert (ids[rows, cols] < len(inst.parts)).all()
        sel = np.random.default_rng(0).choice(len(rows), 150, replace=False)
        pts = render.backproject(out.depth[rows[sel], cols[sel]], rows[sel], cols[sel], VIEW,
                                 3.0, r.intrinsics)
        for p, k in zip(pts, ids[rows[sel], cols[sel]]):
            assert point_triangle_distance(p[None], inst.parts[k].triangles)[0] < 5e-3


def test_textured_render_deterministic_and_only_on_the_object():
    inst = get_family("table").sample(np.random.default_rng(2))
    look = scene.instance_look(inst, np.random.default_rng(0))
    with render.Renderer(96, 96, smooth=True) as r:
        a = scene.render_textured(r, look, VIEW, 3.0)
        b = scene.render_textured(r, look, VIEW, 3.0)
        plain = r.render(look.mesh, *VIEW, 3.0)
    np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_array_equal(a.mask, plain.mask)
    assert (a.color[~a.mask] == plain.color[~plain.mask]).all()
    assert not np.array_equal(a.color[a.mask], plain.color[plain.mask])  # textured


def test_contact_shadow_lies_under_the_object():
    inst = get_family("chair").sample(np.random.default_rng(5), held_out=False)
    look = scene.instance_look(inst, np.random.default_rng(0))
    intr = geometry.Intrinsics.centered(200.0, 128, 128)
    pix, _ = geometry.project_points(inst.keypoints, *VIEW, 3.0, intr)
    box = [pix[:, 0].min() - 20, pix[:, 1].min() - 20, pix[:, 0].max() + 20,
           pix[:, 1].max() + 20]
    from mvkp_jax import preprocess

    transform = preprocess.crop_transform(box, 64)
    shade = scene.contact_shadow(np.random.default_rng(0), look, VIEW, 3.0, intr, transform,
                                 64, light_dir=np.array([0.3, 1.0, 0.2]))
    assert shade.shape == (64, 64) and 0 <= shade.min() and shade.max() < 1
    feet = np.floor(transform.apply(pix[:4])).astype(int)
    assert (shade[feet[:, 1], feet[:, 0]] > 0.05).all()  # dark where the legs stand
    seat_top = np.floor(transform.apply(pix[8:10])).astype(int)  # back top: far above floor
    assert (shade[seat_top[:, 1], seat_top[:, 0]] < shade[feet[:, 1], feet[:, 0]].min()).all()


def test_shifted_lights_never_drawn_otherwise():
    def tints(shifted):
        out = []
        for seed in range(200):
            lights, ambient = synthetic.random_lights(np.random.default_rng(seed), VIEW, shifted)
            out += [light.color for light, _ in lights]
            if shifted:
                assert len(lights) == 1 and ambient <= 0.15
        return np.array(out)

    assert tints(False).min() >= 0.75  # near-white lights
    assert (tints(True).min(axis=1) <= 0.5).all()  # strongly tinted


def test_bundled_photographs_ship_in_the_wheel():
    train, held = backgrounds.bundled_photos(), backgrounds.bundled_photos(held_out=True)
    assert len(train.paths) == len(backgrounds.BUNDLED_PHOTOS) >= 10
    assert {p.name for p in train.paths}.isdisjoint({p.name for p in held.paths})
    assert all("site-packages" in str(p) or "dist-packages" in str(p) for p in train.paths)
    rng = np.random.default_rng(0)
    img = backgrounds.random_background(rng, 24, 32, held, kinds=["photo"])
    assert img.shape == (24, 32, 3) and img.std() > 1


def test_camera_artefacts_jpeg():
    img = (np.indices((48, 48)).sum(0)[..., None] * [3, 2, 1] % 255).astype(np.float32)
    out = scene.camera_artefacts(np.random.default_rng(1), img.copy(), blur_prob=0.0,
                                 jpeg_prob=1.0)
    again = scene.camera_artefacts(np.random.default_rng(1), img.copy(), blur_prob=0.0,
                                   jpeg_prob=1.0)
    np.testing.assert_array_equal(out, again)
    assert out.dtype == np.uint8 and not np.array_equal(out, img.astype(np.uint8))
    assert np.abs(out.astype(float) - img).mean() < 20


def test_appearance_split_is_in_family_and_shifted(tmp_path):
    config = synthetic.SceneConfig(views_per_instance=2, split_fractions=(0.4, 0.1, 0.1, 0.2,
                                                                          0.2))
    root = synthetic.generate("chair", 20, 32, tmp_path / "app", seed=0, config=config,
                              progress=False)
    meta = json.loads((root / "meta.json").read_text())
    assert meta["counts"]["test_appearance"] == 4 and meta["counts"]["test_ood"] == 4
    family = get_family("chair")
    ds = synthetic.load_synthetic(root, "test_appearance")
    for inst in ds.instances:
        assert not family.is_held_out(meta["instance_params"][int(inst)])
    assert ds.batch(np.arange(len(ds)))["image"].shape == (4, 32, 32, 3)
