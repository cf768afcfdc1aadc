"""Synthetic image set: format, determinism, keypoint geometry, resume, corruption, loader."""

import dataclasses
import json

import cv2
import numpy as np
import pytest

from mvkp_jax import geometry, keypoints, preprocess, render
from mvkp_jax.data import backgrounds, clean_renders, synthetic
from mvkp_jax.data.batch import validate_batch
from mvkp_jax.errors import ConfigError
from mvkp_jax.shapes import get_family, template_instance

SIZE = 32
SCENE = synthetic.SceneConfig(views_per_instance=3)


def _generate(path, **kw):
    args = dict(category="chair", num_images=14, image_size=SIZE, out_dir=path, seed=3,
                config=SCENE, progress=False)
    args.update(kw)
    return synthetic.generate(**args)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    return _generate(tmp_path_factory.mktemp("syn") / "chair")


def _annotations(root):
    with np.load(root / "annotations.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_format_and_meta(dataset_dir):
    meta = json.loads((dataset_dir / "meta.json").read_text())
    ann = _annotations(dataset_dir)
    assert meta["complete"] and meta["format_version"] == synthetic.FORMAT_VERSION
    assert meta["num_images"] == 14 and meta["num_instances"] == 5  # ceil(14 / 3)
    assert sum(meta["counts"].values()) == 14
    assert set(ann) == set(synthetic.ANNOTATION_KEYS) and str(ann["category"]) == "chair"
    n = keypoints.get_schema("chair").num_keypoints
    assert ann["keypoints"].shape == (14, n, 2) and ann["angles"].shape == (14, 3)
    assert list(ann["filename"]) == [f"{i:06d}.png" for i in range(14)]
    for name in ann["filename"]:
        assert cv2.imread(str(dataset_dir / "images" / name)).shape == (SIZE, SIZE, 3)
    assert not (dataset_dir / "chunks").exists()
    np.testing.assert_array_equal(ann["instance"], np.arange(14) // 3)


def test_split_is_by_instance(dataset_dir):
    ann = _annotations(dataset_dir)
    owners = {}
    for inst, split in zip(ann["instance"], ann["split"]):
        assert owners.setdefault(int(inst), str(split)) == str(split)
    assert set(owners.values()) == set(synthetic.SPLITS)  # no test_ood asked for
    sets = [set(synthetic.load_synthetic(dataset_dir, s).instances)
            for s in synthetic.SPLITS]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    assert len(synthetic.load_synthetic(dataset_dir, "test_ood")) == 0


def test_split_instances_fractions():
    names = synthetic.split_instances(100, seed=0, fractions=(0.7, 0.2, 0.1))
    assert [int(np.sum(names == s)) for s in synthetic.SPLITS] == [70, 20, 10]
    small = synthetic.split_instances(3, seed=0)
    assert sorted(small) == ["test", "train", "val"]
    np.testing.assert_array_equal(names, synthetic.split_instances(100, 0, (0.7, 0.2, 0.1)))
    four = synthetic.split_instances(100, seed=0, fractions=(0.6, 0.1, 0.1, 0.2))
    assert [int(np.sum(four == s)) for s in synthetic.ALL_SPLITS] == [60, 10, 10, 20, 0]
    assert sorted(synthetic.split_instances(4, 0, (0.9, 0.0, 0.0, 0.1))) == [
        "test", "test_ood", "train", "val"]
    assert "test_ood" not in synthetic.split_instances(10, 0, (0.8, 0.1, 0.1, 0.0))
    with pytest.raises(ValueError, match="fractions"):
        synthetic.split_instances(10, 0, (0.5, 0.5))
    with pytest.raises(ConfigError, match="summing to 1"):  # train is not a silent remainder
        synthetic.split_instances(10, 0, (0.5, 0.3, 0.1))


def _layout_by_hand(splits, starts):
    """{split: [images of each of its instances, in id order]} from an instance layout."""
    sizes = np.diff(starts)
    return {s: [int(n) for n, owner in zip(sizes, splits) if owner == s] for s in set(splits)}


def test_instance_layout_with_one_views_count_is_split_instances():
    """Without test_views_per_instance (and with it equal) the layout is the one every set
    made before the option has: ceil(n / views) instances of views images, the last shorter."""
    for test_views in (None, 3):
        config = dataclasses.replace(SCENE, split_fractions=(0.6, 0.1, 0.1, 0.2),
                                     test_views_per_instance=test_views)
        splits, starts = synthetic.instance_layout(29, 4, config)
        np.testing.assert_array_equal(splits, synthetic.split_instances(10, 4, (0.6, 0.1, 0.1,
                                                                                0.2)))
        assert list(starts) == [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 29]


def test_instance_layout_gives_scoring_splits_their_own_views():
    config = dataclasses.replace(SCENE, views_per_instance=8, test_views_per_instance=1,
                                 split_fractions=(0.5, 0.1, 0.2, 0.15, 0.05))
    splits, starts = synthetic.instance_layout(100, 0, config)
    by_split = _layout_by_hand(splits, starts)
    # Images per split are the fractions of 100; train (50) and val (10) in instances of 8
    # images, the last one shorter; every scored image its own instance.
    assert by_split == {"train": [8] * 6 + [2], "val": [8, 2], "test": [1] * 20,
                        "test_ood": [1] * 15, "test_appearance": [1] * 5}
    assert starts[0] == 0 and starts[-1] == 100 and np.all(np.diff(starts) >= 1)
    again = synthetic.instance_layout(100, 0, config)
    np.testing.assert_array_equal(splits, again[0])
    assert not np.array_equal(splits, synthetic.instance_layout(100, 1, config)[0])
    # Rounding by largest remainders keeps the total; each asked-for split gets an image.
    odd = dataclasses.replace(config, split_fractions=(0.97, 0.01, 0.01, 0.01))
    splits, starts = synthetic.instance_layout(7, 0, odd)
    sizes = {s: sum(n) for s, n in _layout_by_hand(splits, starts).items()}
    assert sizes == {"train": 4, "val": 1, "test": 1, "test_ood": 1} and starts[-1] == 7
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="test_views_per_instance must be an integer"):
            synthetic.instance_layout(10, 0, dataclasses.replace(
                SCENE, test_views_per_instance=bad))


def test_generate_with_one_view_per_scored_instance(tmp_path):
    config = dataclasses.replace(SCENE, test_views_per_instance=1,
                                 split_fractions=(0.5, 0.1, 0.2, 0.2))
    root = _generate(tmp_path / "one", num_images=10, config=config, workers=1)
    meta, ann = json.loads((root / "meta.json").read_text()), _annotations(root)
    assert meta["views_per_instance"] == 3 and meta["test_views_per_instance"] == 1
    assert meta["counts"] == {"train": 5, "val": 1, "test": 2, "test_ood": 2,
                              "test_appearance": 0}
    for split in ("test", "test_ood"):
        ds = synthetic.load_synthetic(root, split)
        assert len(ds) == len(ds.instances) == 2  # one image per object
    train = synthetic.load_synthetic(root, "train")
    assert len(train.instances) == 2  # 3 + 2 views
    family = get_family("chair")
    for inst, split in zip(ann["instance"], ann["split"]):
        assert family.is_held_out(meta["instance_params"][int(inst)]) == (split == "test_ood")
    assert meta["num_instances"] == len(meta["instance_params"]) == len(set(ann["instance"]))
    assert _generate(root, num_images=10, config=config, workers=1) == root  # reused as is
    with pytest.raises(ConfigError, match="other arguments"):
        _generate(root, num_images=10, config=dataclasses.replace(
            config, test_views_per_instance=2))


def test_default_sets_record_no_test_views(dataset_dir):
    """Sets made before test_views_per_instance existed still match their arguments."""
    meta = json.loads((dataset_dir / "meta.json").read_text())
    assert "test_views_per_instance" not in meta["config"]["scene"]
    assert meta["test_views_per_instance"] == meta["views_per_instance"] == 3


def test_out_of_family_split_holds_the_held_out_styles(tmp_path):
    """The split is checked by instance parameters: held-out styles (office chairs,
    stools) are exactly the test_ood instances, never in train/val/test."""
    config = dataclasses.replace(SCENE, split_fractions=(0.4, 0.15, 0.15, 0.3))
    root = _generate(tmp_path / "ood", num_images=30, config=config)  # 10 instances
    meta = json.loads((root / "meta.json").read_text())
    ann = _annotations(root)
    family = get_family("chair")
    assert meta["held_out_styles"] == list(family.held_out_styles) == ["office", "stool"]
    assert meta["counts"]["test_ood"] == 9  # 3 instances x 3 views
    for inst, split in zip(ann["instance"], ann["split"]):
        params = meta["instance_params"][int(inst)]
        assert family.is_held_out(params) == (split == "test_ood"), (split, params["style"])
    ood = synthetic.load_synthetic(root, "test_ood")
    assert len(ood) == 9 and set(ood.instances).isdisjoint(
        synthetic.load_synthetic(root, "train").instances)
    validate_batch(ood.batch(np.arange(len(ood))))
    # A style's absent keypoints (a backless stool's back corners) are never visible.
    for i, inst in enumerate(ann["instance"]):
        built = family.build(meta["instance_params"][int(inst)])
        assert not ann["keypoint_visible"][i][list(built.absent)].any()
        _, dense_ok = keypoints.densify(keypoints.get_schema("chair"), built.keypoints,
                                        built.keypoint_exists())
        assert not ann["dense_visible"][i][~dense_ok].any()


def test_hold_out_styles_false_draws_every_split_from_every_style(tmp_path):
    """For a model meant for real photographs: the held-out styles train too, each instance
    drawn exactly as the family's unrestricted sampler draws it from the same seed."""
    family = get_family("chair")
    splits = np.array(["train"] * 60 + ["val", "test"])
    params = synthetic.instance_params(family, splits, seed=5, hold_out_styles=False)
    reference = [family.sample_params(np.random.default_rng([5, i, 0]), held_out=None)
                 for i in range(len(splits))]
    assert params == reference
    train_styles = {family.style_of(p) for p in params[:60]}
    assert {"office", "stool"} <= train_styles and train_styles <= set(family.styles)
    held = synthetic.instance_params(family, splits, seed=5)  # the default holds them out
    assert not any(family.is_held_out(p) for p in held)
    with pytest.raises(ValueError, match="drop the test_ood split"):
        synthetic.instance_params(family, np.array(["train", "test_ood"]), 5,
                                  hold_out_styles=False)
    config = dataclasses.replace(SCENE, split_fractions=(0.4, 0.15, 0.15, 0.3))
    with pytest.raises(ValueError, match="drop the test_ood split"):
        _generate(tmp_path / "refused", config=config, hold_out_styles=False)
    assert not (tmp_path / "refused").exists()  # refused before anything is written
    root = _generate(tmp_path / "all", num_images=6, hold_out_styles=False)
    meta = json.loads((root / "meta.json").read_text())
    assert meta["held_out_styles"] == [] and meta["config"]["hold_out_styles"] is False
    with pytest.raises(ConfigError, match="other arguments"):  # not reused as a held-out set
        _generate(root, num_images=6)


def test_old_format_version_is_a_clear_error(tmp_path):
    root = _generate(tmp_path / "old", num_images=3)
    meta_path = root / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "format_version": 1}))
    with pytest.raises(ValueError, match="format_version 1.*regenerate"):
        synthetic.load_synthetic(root, "all")


def test_keypoints_match_independent_projection(dataset_dir):
    """Stored crop keypoints == the instance's exact 3D keypoints projected and cropped."""
    meta = json.loads((dataset_dir / "meta.json").read_text())
    ann = _annotations(dataset_dir)
    side = round(SCENE.render_scale * SIZE)
    family = get_family("chair")
    schema = keypoints.get_schema("chair")
    for i in (0, 4, 13):
        # zoom_to_fit: each view's focal fits the object at its distance.
        intr = geometry.Intrinsics.centered(
            render.focal_to_fit(side, distance=float(ann["distance"][i]), fill=0.95), side, side)
        inst = family.build(meta["instance_params"][int(ann["instance"][i])])
        pix, _ = geometry.project_points(inst.keypoints, *ann["angles"][i], ann["distance"][i],
                                         intr)
        want = preprocess.crop_transform(ann["box"][i], SIZE).apply(pix)
        np.testing.assert_allclose(ann["keypoints"][i], want, atol=2e-3)
        dense3d, _ = keypoints.densify(schema, inst.keypoints)  # exact under perspective
        dpix, _ = geometry.project_points(dense3d, *ann["angles"][i], ann["distance"][i], intr)
        want = preprocess.crop_transform(ann["box"][i], SIZE).apply(dpix)
        np.testing.assert_allclose(ann["dense_keypoints"][i], want, atol=2e-3)
        # Visible points lie inside the crop box.
        vis = ann["keypoint_visible"][i]
        box_px = preprocess.crop_transform(ann["box"][i], SIZE).apply(ann["box"][i].reshape(2, 2))
        inside = np.all((ann["keypoints"][i] >= box_px[0]) & (ann["keypoints"][i] <= box_px[1]), 1)
        assert np.all(inside[vis])


def test_deterministic_for_seed(dataset_dir, tmp_path):
    again = _generate(tmp_path / "again")
    a, b = _annotations(dataset_dir), _annotations(again)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    img_a = cv2.imread(str(dataset_dir / "images" / "000005.png"))
    np.testing.assert_array_equal(img_a, cv2.imread(str(again / "images" / "000005.png")))
    other = _annotations(_generate(tmp_path / "other", seed=4))
    assert not np.allclose(a["angles"], other["angles"])


def test_never_the_template(dataset_dir):
    meta = json.loads((dataset_dir / "meta.json").read_text())
    template = template_instance("chair").params
    assert all(p != template for p in meta["instance_params"])


def test_loader_batches_and_seeded_shuffle(dataset_dir):
    ds = synthetic.load_synthetic(dataset_dir, "all")
    batch = ds.batch([0, 3, 5])
    validate_batch(batch)
    assert batch["image"].dtype == np.float32 and batch["image"].shape == (3, SIZE, SIZE, 3)
    assert 0.0 <= batch["image"].min() and batch["image"].max() <= 1.0
    raw = cv2.cvtColor(cv2.imread(str(dataset_dir / "images" / "000003.png")), cv2.COLOR_BGR2RGB)
    np.testing.assert_allclose(batch["image"][1], raw / 255.0, atol=1e-6)
    epochs = [np.concatenate([b["instance"] for b in ds.iterate(4, seed=1, epochs=1,
                                                                   drop_remainder=False)])
              for _ in range(2)]
    np.testing.assert_array_equal(epochs[0], epochs[1])
    np.testing.assert_array_equal(np.sort(epochs[0]), np.sort(ds.annotations["instance"]))
    first = [next(ds.iterate(4, seed=s))["angles"] for s in (1, 2)]
    assert not np.array_equal(first[0], first[1])
    cached = synthetic.load_synthetic(dataset_dir, "all", cache_images=True)
    np.testing.assert_array_equal(cached.batch([0, 3, 5])["image"], batch["image"])
    with pytest.raises(ValueError, match="split"):
        synthetic.load_synthetic(dataset_dir, "training")


def test_interrupted_run_resumes_to_the_same_set(dataset_dir, tmp_path, monkeypatch):
    real = synthetic._render_chunk
    calls = []

    def failing(*args, **kw):
        if len(calls) == 2:
            raise KeyboardInterrupt("simulated crash")
        calls.append(args[3])
        return real(*args, **kw)

    monkeypatch.setattr(synthetic, "_render_chunk", failing)
    root = tmp_path / "crash"
    with pytest.raises(KeyboardInterrupt):
        _generate(root, workers=1)  # in-process: the patched _render_chunk is called
    assert not (root / "annotations.npz").exists()
    with pytest.raises(FileNotFoundError, match="annotations.npz"):
        synthetic.load_synthetic(root)
    calls.clear()
    monkeypatch.setattr(synthetic, "_render_chunk", lambda *a, **k: calls.append(a[3]) or
                        real(*a, **k))
    _generate(root, workers=1)
    assert calls == [6, 9, 12]  # only the 3 unfinished instances were rendered
    a, b = _annotations(dataset_dir), _annotations(root)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_other_arguments_need_overwrite(tmp_path):
    root = _generate(tmp_path / "x", num_images=3)
    with pytest.raises(ValueError, match="num_images"):
        _generate(root, num_images=4)
    _generate(root, num_images=4, overwrite=True)
    assert len(synthetic.load_synthetic(root, "all")) == 4


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_corrupt_annotation_names_file(tmp_path, damage):
    root = _generate(tmp_path / damage, num_images=3)
    path = root / "annotations.npz"
    data = path.read_bytes()
    path.write_bytes(b"not a zip file" if damage == "garbage" else data[: len(data) // 2])
    with pytest.raises(ValueError, match=str(path)):
        synthetic.load_synthetic(root, "all")


def test_occluder_hides_keypoints(monkeypatch):
    def left_half(rng, box, h, w, photos=None):
        mask = np.zeros((h, w), bool)
        mask[:, : w // 2] = True
        return mask, np.zeros((h, w, 3), np.uint8)

    monkeypatch.setattr(backgrounds, "random_occluder", left_half)
    config = dataclasses.replace(SCENE, occluder_prob=1.0, truncation_prob=0.0, box_jitter=0.0)
    inst = get_family("table").sample(np.random.default_rng(0))
    side = 64
    with render.Renderer(side, side, render.focal_to_fit(side, 2.2, fill=0.95),
                         smooth=True) as r:
        for seed in range(3):
            view = synthetic.render_real_like(r, inst, SIZE, np.random.default_rng(seed),
                                              config=config)
            assert view["occluded"]
            assert not view["keypoint_visible"][view["keypoints"][:, 0] < SIZE // 2].any()
            assert not view["dense_visible"][view["dense_keypoints"][:, 0] < SIZE // 2].any()


def test_viewpoint_distribution():
    rng = np.random.default_rng(0)
    views = np.array([synthetic.sample_viewpoint(rng)[0] for _ in range(3000)])
    dists = np.array([synthetic.sample_viewpoint(rng)[1] for _ in range(200)])
    assert views[:, 0].min() >= 0 and views[:, 0].max() < 360
    assert np.histogram(views[:, 0], bins=4, range=(0, 360))[0].min() > 600
    in_band = np.mean((views[:, 1] >= 0) & (views[:, 1] <= 30))
    assert 0.8 < in_band < 0.97  # mostly 0-30 degrees, with tails
    assert np.abs(views[:, 2]).max() <= 20 and abs(np.median(views[:, 2])) < 0.5
    assert dists.min() >= SCENE.distance_range[0] and dists.max() <= SCENE.distance_range[1]


def test_template_renders():
    views = clean_renders.render_template_views("chair", 3, SIZE)
    validate_batch(views)
    np.testing.assert_allclose(views["angles"], geometry.template_view_angles(3))
    np.testing.assert_array_equal(views["instance"], 0)
    assert views["image"][:, 0, 0].max() == 0.0  # clean black background
    again = clean_renders.render_template_views("chair", 3, SIZE)
    np.testing.assert_array_equal(views["image"], again["image"])
    pool = clean_renders.random_template_renders("chair", 4, SIZE, np.random.default_rng(5))
    np.testing.assert_allclose(pool["angles"],
                               render.sample_random_views(np.random.default_rng(5), 4),
                               atol=1e-4)


def test_clean_instances():
    batch = clean_renders.render_clean_instances("sofa", 5, SIZE, np.random.default_rng(0),
                                             views_per_instance=2)
    validate_batch(batch)
    np.testing.assert_array_equal(batch["instance"], [0, 0, 1, 1, 2])
    assert batch["image"][:, 0, 0].max() == 0.0


def test_photo_backgrounds(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        backgrounds.PhotoPool(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="no images"):
        backgrounds.PhotoPool(tmp_path)
    photo = np.zeros((40, 60, 3), np.uint8)
    photo[..., 2] = 255  # pure red in BGR
    cv2.imwrite(str(tmp_path / "red.png"), photo)
    pool = backgrounds.PhotoPool(tmp_path)
    img = pool.sample(np.random.default_rng(0), 16, 16)
    np.testing.assert_allclose(img, np.broadcast_to([255.0, 0.0, 0.0], img.shape))
    bg = backgrounds.random_background(np.random.default_rng(0), 16, 16, pool, kinds=["photo"])
    assert bg.shape == (16, 16, 3) and bg.dtype == np.uint8
    with pytest.raises(ValueError, match="photo"):
        backgrounds.random_background(np.random.default_rng(0), 8, 8, kinds=["photo"])
    with pytest.raises(ValueError, match="kinds"):
        backgrounds.random_background(np.random.default_rng(0), 8, 8, kinds=["marble"])


def test_make_data_entry_point(tmp_path):
    from experiments.make_data import make_data

    summary = make_data("bed", 4, SIZE, tmp_path / "bed", seed=1, views_per_instance=2,
                        progress=False)
    assert summary["num_instances"] == 2 and sum(summary["counts"].values()) == 4
    ds = synthetic.load_synthetic(tmp_path / "bed", "all")
    assert ds.category == "bed" and ds.batch([0])["keypoints"].shape == (1, 10, 2)


def test_make_data_split_fractions_and_hold_out_styles(tmp_path):
    """The entry point's fractions give each split its share of instances (one view each), the
    held-out styles only in test_ood; bad fractions are refused before anything is written."""
    from experiments.make_data import make_data

    root = tmp_path / "ood"
    summary = make_data("chair", 8, SIZE, root, seed=2, views_per_instance=1,
                        split_fractions=(0.5, 0.125, 0.125, 0.25), progress=False, workers=1)
    counts = summary["counts"]
    assert [counts[s] for s in ("train", "val", "test", "test_ood")] == [4, 1, 1, 2]
    meta, ann, family = json.loads((root / "meta.json").read_text()), _annotations(root), \
        get_family("chair")
    for inst, split in zip(ann["instance"], ann["split"]):
        assert family.is_held_out(meta["instance_params"][int(inst)]) == (split == "test_ood")
    one = make_data("chair", 8, SIZE, tmp_path / "one", seed=2, views_per_instance=4,
                    test_views_per_instance=1, split_fractions=(0.5, 0.125, 0.125, 0.25),
                    progress=False, workers=1)
    assert one["counts"] == counts and one["num_instances"] == 5  # train: 1 of 4 views
    for bad in [(0.5, 0.5), (0.8, 0.1, 0.2), (0.9, -0.1, 0.1, 0.1), (0.2,) * 6,
                (0.5, float("nan"), 0.25, 0.25)]:
        with pytest.raises(ConfigError, match="summing to 1"):
            make_data("chair", 8, SIZE, tmp_path / "bad", split_fractions=bad, progress=False)
    with pytest.raises(ConfigError, match="drop the test_ood split"):
        make_data("chair", 8, SIZE, tmp_path / "bad", split_fractions=(0.5, 0.2, 0.2, 0.1),
                  hold_out_styles=False, progress=False)
    assert not (tmp_path / "bad").exists()


def test_truncated_crop_hides_points_outside_and_zero_pads():
    config = dataclasses.replace(SCENE, occluder_prob=0.0, truncation_prob=1.0)
    inst = get_family("chair").sample(np.random.default_rng(1))
    side = 64
    hidden = 0
    with render.Renderer(side, side, render.focal_to_fit(side, 2.2, fill=0.95),
                         smooth=True) as r:
        for seed in range(4):
            view = synthetic.render_real_like(r, inst, SIZE, np.random.default_rng(seed),
                                              config=config)
            assert view["truncated"]
            (x1, y1), (x2, y2) = preprocess.crop_transform(view["box"], SIZE).apply(
                view["box"].reshape(2, 2))
            kp = view["keypoints"]
            outside = (kp[:, 0] < x1) | (kp[:, 0] >= x2) | (kp[:, 1] < y1) | (kp[:, 1] >= y2)
            assert not view["keypoint_visible"][outside].any()
            hidden += int(outside.sum())
            centres = np.arange(SIZE) + 0.5
            pad = ((centres < y1) | (centres >= y2))[:, None] | ((centres < x1) |
                                                                 (centres >= x2))[None]
            assert (view["image"][pad] == 0).all()
    assert hidden > 0  # truncation did cut keypoints off


def test_a_set_from_an_older_shape_generator_is_not_reused(dataset_dir, tmp_path, monkeypatch):
    import dataclasses as dc
    import shutil

    from mvkp_jax.data import synthetic as syn
    from mvkp_jax.errors import ConfigError
    copy = tmp_path / "chair"
    shutil.copytree(dataset_dir, copy)
    family = syn.get_family("chair")
    newer = dc.replace(family, version=family.version + 1)
    monkeypatch.setattr(syn, "get_family", lambda category: newer)
    with pytest.raises(ConfigError, match="shape_version"):
        _generate(copy)
