"""The descriptor report's measurements against hand-built cases with known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mvkp_jax import correspondence, descriptor_report, geometry
from mvkp_jax.keypoints import CATEGORIES, get_schema

STRIDE = 4
SIZE = 32  # 8 x 8 cells
CELLS = SIZE // STRIDE
LEVELS = 32.0  # a cell's label is stored in the image as label / LEVELS


def test_azimuth_gap_wraps():
    np.testing.assert_allclose(geometry.azimuth_gap([350.0, 0.0, 90.0, 10.0],
                                                    [10.0, 180.0, 270.0, 10.0]),
                               [20.0, 180.0, 180.0, 0.0])


def test_gap_bins_edges():
    np.testing.assert_array_equal(descriptor_report.gap_bins(
        np.array([0.0, 29.9, 30.0, 95.0, 179.0, 180.0])), [0, 0, 1, 3, 5, 5])


@pytest.mark.parametrize("category", CATEGORIES)
def test_part_groups_partition_the_sparse_keypoints(category):
    schema = get_schema(category)
    members = sorted(k for g in schema.part_groups for k in g)
    assert members == list(range(schema.num_keypoints))


def test_part_of_keeps_ungrouped_points_apart():
    np.testing.assert_array_equal(descriptor_report.part_of(((0, 2),), 4), [0, 2, 0, 4])


def test_identity_and_nearest_keypoints_hand_built():
    # One image, one view, three keypoints on a line at x = 0, 10, 20.
    query = np.array([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]])
    visible = np.array([[True, True, True]])
    # Peaks: k0 at its own point, k1 nearer k2 (x = 16), k2 at x = 4 (nearest k0).
    peaks = np.array([[[[0.0, 0.0], [16.0, 0.0], [4.0, 0.0]]]])
    dist = descriptor_report.peak_keypoint_distances(peaks, query)
    np.testing.assert_allclose(dist[0, 0, 1], [16.0, 6.0, 4.0])  # peak k1 to each keypoint
    hit, counted = descriptor_report.identity_hits(dist, visible, np.array([[True, True, False]]))
    np.testing.assert_array_equal(hit, [[[True, False, False]]])
    np.testing.assert_array_equal(counted, [[[True, True, False]]])  # k2 hidden in the view
    np.testing.assert_array_equal(
        descriptor_report.nearest_keypoints(dist, visible), [[[0, 2, 0]]])
    # A hidden query keypoint is never the nearest one.
    np.testing.assert_array_equal(
        descriptor_report.nearest_keypoints(dist, np.array([[True, True, False]])),
        [[[0, 1, 0]]])


def _label_encoder(num_labels: int):
    """An 'encoder' that reads each cell's label from the image: one-hot descriptors."""
    def encode(images):
        labels = jnp.round(images[:, STRIDE // 2::STRIDE, STRIDE // 2::STRIDE, 0] * LEVELS)
        return jax.nn.one_hot(labels.astype(jnp.int32), num_labels + 1)
    return encode


def _scene(rng, n_images, labels_of_keypoint, azimuths):
    """Images whose keypoint k sits at a distinct random cell labelled labels_of_keypoint[k]
    (background label 0); the other fields are what the report reads."""
    n = len(labels_of_keypoint)
    images = np.zeros((n_images, SIZE, SIZE, 3), np.float32)
    keypoints = np.zeros((n_images, n, 2), np.float32)
    for i in range(n_images):
        cells = rng.choice(CELLS * CELLS, n, replace=False)
        uv = np.stack([cells % CELLS, cells // CELLS], -1)
        keypoints[i] = np.asarray(correspondence.grid_to_keypoints(uv, STRIDE))
        for k, (u, v) in enumerate(uv):
            images[i, v * STRIDE:(v + 1) * STRIDE, u * STRIDE:(u + 1) * STRIDE, 0] = (
                labels_of_keypoint[k] / LEVELS)
    angles = np.zeros((n_images, 3), np.float32)
    angles[:, 0] = azimuths
    num_dense = get_schema("chair").num_dense
    return {"image": images, "keypoints": keypoints,
            "keypoint_visible": np.ones((n_images, n), bool), "angles": angles,
            "dense_keypoints": np.zeros((n_images, num_dense, 2), np.float32),
            "dense_visible": np.zeros((n_images, num_dense), bool)}


@pytest.mark.parametrize("labelling", ["keypoint", "part"])
def test_evaluate_descriptors_on_label_encoders(labelling):
    schema = get_schema("chair")
    n = schema.num_keypoints
    part = descriptor_report.part_of(schema.part_groups, n)
    # "keypoint": every keypoint its own descriptor (a perfect encoder); "part": one
    # descriptor per part kind (it knows the part but not which leg).
    labels = np.arange(n) + 1 if labelling == "keypoint" else part + 1
    rng = np.random.default_rng(0)
    test = _scene(rng, 12, labels, rng.uniform(0, 360, 12))
    views = _scene(rng, 3, labels, [0.0, 120.0, 240.0])
    pool = _scene(rng, 4, labels, [0.0, 90.0, 180.0, 270.0])
    metrics, per_image = descriptor_report.evaluate_descriptors(
        jax.jit(_label_encoder(int(labels.max()))), test, pool, views, category="chair",
        stride=STRIDE, temperature=0.05)
    assert metrics["part_identity"]["value"] == 1.0
    confusion = np.asarray(metrics["confusion"])
    assert confusion.sum() == per_image["identity_count"].sum() == 12 * 3 * n
    off_part = part[:, None] != part[None, :]
    assert confusion[off_part].sum() == 0  # never a peak on another part kind
    if labelling == "keypoint":
        assert metrics["keypoint_identity"]["value"] == 1.0
        assert metrics["keypoint_identity_nearest_view"]["value"] == 1.0
        np.testing.assert_array_equal(confusion, np.diag(np.diag(confusion)))
        assert all(e["value"] == 1.0 for e in metrics["identity_by_view_gap"] if e["count"])
    else:
        # Ties within a part go to one cell: per part, one keypoint is found in each image.
        assert metrics["keypoint_identity"]["value"] < 0.5
    # One nearest view per image: its count is a third of all.
    assert per_image["identity_nearest_count"].sum() * 3 == per_image["identity_count"].sum()
    assert sum(e["count"] for e in metrics["identity_by_view_gap"]) == confusion.sum()


def test_pooled_ratio_of_splits_hand_values():
    # Split a pools 4/6 over its two images, split b 2/8 (both of its images 1/4).
    ratio = descriptor_report._pooled_ratio_of_splits(
        np.array([1, 3]), np.array([2, 4]), np.array([1, 1]), np.array([4, 4]), seed=0)
    assert ratio["value"] == pytest.approx((4 / 6) / 0.25)
    # Resampling a's images gives 1/2, 4/6 or 3/4 over b's fixed 1/4: ratios 2, 8/3 and 3.
    assert 2.0 <= ratio["low"] < ratio["value"] < ratio["high"] <= 3.0
    same = descriptor_report._pooled_ratio_of_splits(
        np.array([1, 3, 2]), np.array([2, 4, 5]), np.array([1, 3, 2]), np.array([2, 4, 5]), 0)
    assert same["value"] == 1.0 and same["low"] < 1.0 < same["high"]


def test_split_summary_ratios_and_markdown():
    """A part-only encoder on the shifted split against a perfect one in family: the
    summary's identity ratio is the part encoder's identity (the base's is 1)."""
    schema = get_schema("chair")
    part = descriptor_report.part_of(schema.part_groups, schema.num_keypoints)
    rng = np.random.default_rng(1)
    scored = {}
    for name, labels in (("keypoint", np.arange(schema.num_keypoints) + 1),
                         ("part", part + 1)):
        test = _scene(rng, 10, labels, rng.uniform(0, 360, 10))
        views = _scene(rng, 3, labels, [0.0, 120.0, 240.0])
        pool = _scene(rng, 4, labels, [0.0, 90.0, 180.0, 270.0])
        scored[name] = descriptor_report.evaluate_descriptors(
            jax.jit(_label_encoder(int(labels.max()))), test, pool, views, category="chair",
            stride=STRIDE, temperature=0.05)
    base_metrics, base_per_image = scored["keypoint"]
    summary = descriptor_report.split_summary(*scored["part"], base_per_image, seed=0)
    part_identity = scored["part"][0]["keypoint_identity"]["value"]
    assert base_metrics["keypoint_identity"]["value"] == 1.0
    assert summary["keypoint_identity_ratio"]["value"] == pytest.approx(part_identity)
    assert summary["keypoint_identity"]["value"] == part_identity
    assert summary["num_images"] == 10
    markdown = descriptor_report.format_markdown({**base_metrics,
                                                  "by_split": {"test_ood": summary}})
    row = next(line for line in markdown.splitlines() if line.startswith("| test_ood |"))
    assert f"{part_identity:.3f}" in row
    assert "By test split" in markdown


def test_group_sums_by_hand():
    from mvkp_jax.bootstrap import group_sums
    hits, counts = group_sums(np.array([5, -1, 5, 2]), [1, 2, 3, 4], [10, 20, 30, 40])
    # groups in id order: 2 -> image 3; 5 -> images 0 and 2; the unknown image alone.
    np.testing.assert_array_equal(hits, [4, 4, 2])
    np.testing.assert_array_equal(counts, [40, 40, 20])
    same = group_sums(None, [1, 2], [3, 4])
    np.testing.assert_array_equal(same[0], [1, 2])


def test_grouped_pck_intervals_of_copied_views_are_the_one_copy_intervals():
    """Eight identical views of each object, resampled by object: the group sums are eight
    times each image's hits and counts, so every ratio (and the interval) is the one-copy
    image bootstrap's; resampling the 8 x 30 views as images is far narrower."""
    rng = np.random.default_rng(2)
    hits, counts = rng.integers(0, 6, 30), rng.integers(6, 12, 30)
    copies = np.repeat(np.arange(30), 8)
    grouped = descriptor_report._ratio_interval(hits[copies], counts[copies], seed=0,
                                                groups=copies)
    assert grouped == pytest.approx(descriptor_report._ratio_interval(hits, counts, seed=0))
    narrow = descriptor_report._ratio_interval(hits[copies], counts[copies], seed=0)
    assert narrow[1] - narrow[0] < 0.6 * (grouped[1] - grouped[0])
    b_hits, b_counts = rng.integers(3, 9, 20), np.full(20, 10)
    b_copies = np.repeat(np.arange(20), 8)
    ratio = descriptor_report._pooled_ratio_of_splits(
        hits[copies], counts[copies], b_hits[b_copies], b_counts[b_copies], seed=0,
        groups_a=copies, groups_b=b_copies)
    one = descriptor_report._pooled_ratio_of_splits(hits, counts, b_hits, b_counts, seed=0)
    assert (ratio["low"], ratio["high"]) == pytest.approx((one["low"], one["high"]))


def test_evaluate_descriptors_resamples_the_objects_a_split_records():
    schema = get_schema("chair")
    labels = np.arange(schema.num_keypoints) + 1
    rng = np.random.default_rng(3)
    test = {**_scene(rng, 12, labels, rng.uniform(0, 360, 12)),
            "instance": np.repeat(np.arange(4), 3)}
    views = _scene(rng, 3, labels, [0.0, 120.0, 240.0])
    pool = _scene(rng, 4, labels, [0.0, 90.0, 180.0, 270.0])
    metrics, per_image = descriptor_report.evaluate_descriptors(
        jax.jit(_label_encoder(int(labels.max()))), test, pool, views, category="chair",
        stride=STRIDE, temperature=0.05)
    assert metrics["intervals_resample"] == "instances" and metrics["num_instances"] == 4
    np.testing.assert_array_equal(per_image["instance"], test["instance"])
    assert "intervals over the 4 objects of the images" in descriptor_report.format_markdown(
        metrics)
    real = {**test, "instance": np.full(12, -1)}  # photographs: objects not known
    metrics, _ = descriptor_report.evaluate_descriptors(
        jax.jit(_label_encoder(int(labels.max()))), real, pool, views, category="chair",
        stride=STRIDE, temperature=0.05)
    assert metrics["intervals_resample"] == "images" and "num_instances" not in metrics


def test_paired_pck_difference_of_stage_1_variants_resamples_shared_objects():
    from mvkp_jax.sweeps.descriptor_table import paired_ratio_difference
    rng = np.random.default_rng(4)
    a = {"hits": rng.integers(0, 6, 25), "count": np.full(25, 8)}
    b = {"hits": rng.integers(0, 6, 25), "count": np.full(25, 8)}
    copies = np.repeat(np.arange(25), 8)
    a8 = {k: v[copies] for k, v in a.items()} | {"instance": copies}
    b8 = {k: v[copies] for k, v in b.items()} | {"instance": copies}
    one = paired_ratio_difference(a, b, "hits", "count")
    grouped = paired_ratio_difference(a8, b8, "hits", "count")
    assert (grouped["low"], grouped["high"]) == pytest.approx((one["low"], one["high"]))
    other = paired_ratio_difference(a8, {**b8, "instance": copies[::-1]}, "hits", "count")
    assert other["high"] - other["low"] < 0.6 * (one["high"] - one["low"])  # images
