"""Stage-1 quality on held-out instances: is each descriptor specific to its part and view?

Three measurements, each on the test split (instances never seen in training):

- **PCK** at 4, 8 and 16 px: every visible skeleton point of a test image is matched to its
  nearest descriptor in a random template render (the stage-1 pairs); a hit lies within the
  threshold of the true point. 95% bootstrap intervals resample the test objects where
  the split records them (8 views of one chair are not independent draws), else images.
- **Keypoint identity**: for each sparse keypoint k of each of the m fixed template views
  (where it is visible), the peak of its correspondence map over a test image (where it is
  visible) is nearer the image's keypoint k than any other visible keypoint. This is what
  stage 2 reads: a map that peaks on the wrong leg tells it the wrong pose.
- **View distinctness**: the mean Jensen-Shannon divergence (bits, in [0, 1]) between the maps
  of one keypoint computed from different template views, over keypoints, view pairs and
  test images. Near 0, extra views add nothing.

And what limits them:

- **Part identity**: the fraction of those peaks that land nearest *some* keypoint of the
  right part kind (any leg for a leg, ``KeypointSchema.part_groups``), and the confusion
  matrix (template keypoint -> nearest query keypoint). High part identity with low keypoint
  identity means the descriptors know the part but not which of its symmetric copies.
- **By azimuth gap**: keypoint identity binned by the azimuth between the query and the
  template view, and PCK binned by the azimuth between the query and its partner render;
  ``keypoint_identity_nearest_view`` counts only each query's nearest template view (within
  180 / m degrees of it), the map stage 2 can trust most.

On a synthetic set with shifted test splits (held-out styles, held-out appearance),
``score_encoder`` also reports PCK and keypoint identity on each of them, and each
statistic's ratio to the in-family test split (``by_split``): the stage-1 side of the
generalisation gap.

``evaluate_descriptors`` computes them from an encode function; ``write_descriptor_report``
writes ``report.json``, ``report.md``, ``per_image.npz`` (for paired comparisons) and
``maps.png`` (maps over test images with the true keypoint marked, one colour scale).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from mvkp_jax import atomic, bootstrap, correspondence, geometry
from mvkp_jax import workdir as wd
from mvkp_jax.batching import map_batches
from mvkp_jax.keypoints import get_schema

REPORT_DIR = wd.DESCRIPTOR_REPORT_DIR  # experiments/compare_losses reads it
PCK_THRESHOLDS = (4.0, 8.0, 16.0)
AZIMUTH_GAP_EDGES = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0)  # degrees; last bin closed
EncodeFn = Callable[[np.ndarray], np.ndarray]


def encode_batched(encode: Callable[[jax.Array], jax.Array], images: np.ndarray,
                   batch_size: int = 32) -> np.ndarray:
    """``encode`` over (B, H, W, 3) images in fixed-size batches (one compilation): (B, h, w, d)."""
    return map_batches(encode, images, batch_size)


def nearest_match_errors(desc1: np.ndarray, desc2: np.ndarray, points1: np.ndarray,
                         points2: np.ndarray, stride: int) -> np.ndarray:
    """Pixel error of each point's nearest-descriptor match: (B, P).

    The descriptor of image 1 at each point (bilinear, as the losses sample it) is compared
    with every cell of image 2; the error is the distance from the best cell's centre to the
    true point in image 2.
    """
    b, h, w, d = desc2.shape
    f1 = jax.vmap(lambda m, p: correspondence.sample_descriptors(m, p, stride))(
        jnp.asarray(desc1), jnp.asarray(points1, jnp.float32))
    best = jnp.argmax(jnp.einsum("bpd,bcd->bpc", f1, jnp.asarray(desc2).reshape(b, h * w, d)),
                      axis=-1)
    cell = jnp.stack([best % w, best // w], axis=-1).astype(jnp.float32)
    pixel = correspondence.grid_to_keypoints(cell, stride)
    return np.asarray(jnp.linalg.norm(pixel - jnp.asarray(points2), axis=-1))


def _ratio_interval(hits: np.ndarray, counts: np.ndarray, seed: int, level: float = 0.95,
                    groups: np.ndarray | None = None) -> tuple[float, float]:
    """Percentile-bootstrap interval of sum(hits) / sum(counts), resampling images, or
    whole objects where ``groups`` (B,) names each image's (``bootstrap.group_sums``)."""
    hits, counts = bootstrap.group_sums(groups, hits, counts)
    keep = counts > 0
    hits, counts = hits[keep].astype(np.float64), counts[keep].astype(np.float64)
    if len(hits) < 2:
        return float("nan"), float("nan")

    def ratio(h, c, axis=-1):
        return h.sum(axis) / np.maximum(c.sum(axis), 1e-12)

    res = stats.bootstrap((hits, counts), ratio, paired=True, vectorized=True, axis=-1,
                          n_resamples=2000, confidence_level=level, method="percentile",
                          rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _js_bits(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Jensen-Shannon divergence in bits of distributions on the last axis."""
    m = 0.5 * (p + q)

    def kl(a, b):
        return np.sum(np.where(a > 0, a * (np.log2(np.maximum(a, 1e-30))
                                           - np.log2(np.maximum(b, 1e-30))), 0.0), axis=-1)

    return np.clip(0.5 * kl(p, m) + 0.5 * kl(q, m), 0.0, 1.0)


def peak_keypoint_distances(peaks: np.ndarray, query_kp: np.ndarray) -> np.ndarray:
    """(B, m, N, N) pixel distance from each map's peak (B, m, N, 2) to every query keypoint
    (B, N, 2); entry [b, v, k, j] is peak k of view v to keypoint j."""
    return np.linalg.norm(peaks[:, :, :, None, :] - query_kp[:, None, None, :, :], axis=-1)


def identity_hits(dist: np.ndarray, query_vis: np.ndarray, template_vis: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Keypoint-identity outcomes.

    Args:
      dist: (B, m, N, N) ``peak_keypoint_distances`` of the maps' peaks.
      query_vis: (B, N) bool, keypoint visible in the test image.
      template_vis: (m, N) bool, keypoint visible in the template view.
    Returns:
      hit (B, m, N) bool (the peak is strictly nearer keypoint k than every other visible
      keypoint) and counted (B, m, N) bool (k visible in both, and another keypoint visible).
    """
    n = dist.shape[-1]
    own = dist[..., np.arange(n), np.arange(n)]                        # (B, m, N)
    others = np.where(np.eye(n, dtype=bool)[None, None] | ~query_vis[:, None, None, :],
                      np.inf, dist)
    nearest_other = others.min(-1)
    counted = (query_vis[:, None, :] & template_vis[None]
               & (query_vis.sum(-1) >= 2)[:, None, None])
    return (own < nearest_other) & counted, counted


def nearest_keypoints(dist: np.ndarray, query_vis: np.ndarray) -> np.ndarray:
    """(B, m, N) index of the visible query keypoint nearest each peak (dist (B, m, N, N) from
    ``peak_keypoint_distances``, query_vis (B, N)); an image with none visible gets 0."""
    return np.where(query_vis[:, None, None, :], dist, np.inf).argmin(-1)


def part_of(groups: Sequence[Sequence[int]], n: int) -> np.ndarray:
    """(n,) the part group of each sparse keypoint (a keypoint in no group is its own)."""
    part = np.arange(n) + len(groups)
    for g, members in enumerate(groups):
        part[list(members)] = g
    return part


def gap_bins(gap: np.ndarray, edges: Sequence[float] = AZIMUTH_GAP_EDGES) -> np.ndarray:
    """Bin index of each azimuth gap (degrees in [0, 180]); the last bin includes 180."""
    return np.clip(np.searchsorted(np.asarray(edges), gap, side="right") - 1, 0, len(edges) - 2)


def _binned_ratio(hits: np.ndarray, counted: np.ndarray, bins: np.ndarray, num_bins: int
                  ) -> list[dict[str, float]]:
    """hits / counted within each bin (all three arrays of one shape): value and count."""
    out = []
    for b in range(num_bins):
        sel = counted & (bins == b)
        n = int(sel.sum())
        out.append({"value": float(hits[sel].sum() / n) if n else None, "count": n})
    return out


def evaluate_descriptors(encode: Callable[[jax.Array], jax.Array], test: Mapping[str, np.ndarray],
                         pool: Mapping[str, np.ndarray], views: Mapping[str, np.ndarray], *,
                         category: str, stride: int, temperature: float, seed: int = 0,
                         thresholds: Sequence[float] = PCK_THRESHOLDS, max_images: int = 600
                         ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The three stage-1 measurements (module docstring) on up to ``max_images`` test images.

    Args:
      encode: images (B, H, W, 3) in [0, 1] -> unit-norm descriptor maps (B, h, w, d).
      test: test-split batch (``data.batch`` format).
      pool: random template renders (stage-1 partners); views: the m fixed template views.
      temperature: the softmax temperature of the correspondence maps (model config).
    Returns:
      (metrics, per_image): metrics is JSON-ready; per_image holds, per test image, the PCK
      hits and counts per threshold and the identity hits and counts (paired comparisons).
    """
    schema = get_schema(category)
    n_img = min(len(test["image"]), max_images)
    images = np.asarray(test["image"][:n_img], np.float32)
    rng = np.random.default_rng([seed, 11])
    t_idx = rng.integers(0, len(pool["image"]), n_img)
    skeleton = schema.num_dense  # only skeleton points: comparable across supervisions
    p1 = np.asarray(test["dense_keypoints"][:n_img, :skeleton], np.float32)
    p2 = np.asarray(pool["dense_keypoints"][t_idx, :skeleton], np.float32)
    valid = (np.asarray(test["dense_visible"][:n_img, :skeleton], bool)
             & np.asarray(pool["dense_visible"][t_idx, :skeleton], bool))

    desc_test = encode_batched(encode, images)
    desc_pool = encode_batched(encode, np.asarray(pool["image"][t_idx], np.float32))
    errors = np.concatenate([nearest_match_errors(desc_test[i:i + 64], desc_pool[i:i + 64],
                                                  p1[i:i + 64], p2[i:i + 64], stride)
                             for i in range(0, n_img, 64)])
    counts = valid.sum(-1)
    per_image: dict[str, np.ndarray] = {"pck_count": counts}
    metrics: dict[str, Any] = {"num_images": int(n_img), "num_points": int(counts.sum()),
                               "azimuth_gap_edges": list(AZIMUTH_GAP_EDGES)}
    # Views of one object are not independent draws: intervals resample objects where known.
    groups = None
    if "instance" in test:
        per_image["instance"] = np.asarray(test["instance"][:n_img])
        groups = bootstrap.known_groups(per_image["instance"])
    metrics["intervals_resample"] = "images" if groups is None else "instances"
    if groups is not None:
        metrics["num_instances"] = int(np.unique(groups).size)
    query_azimuth = np.asarray(test["angles"][:n_img, 0], np.float64)
    pair_bins = np.broadcast_to(gap_bins(geometry.azimuth_gap(
        query_azimuth, np.asarray(pool["angles"][t_idx, 0])))[:, None], valid.shape)
    num_bins = len(AZIMUTH_GAP_EDGES) - 1
    metrics["pck_by_pair_gap"] = {}
    for t in thresholds:
        hits = ((errors < t) & valid).sum(-1)
        per_image[f"pck_{t:g}_hits"] = hits
        lo, hi = _ratio_interval(hits, counts, seed, groups=groups)
        metrics[f"pck_{t:g}"] = {"value": float(hits.sum() / max(counts.sum(), 1)),
                                 "low": lo, "high": hi}
        metrics["pck_by_pair_gap"][f"{t:g}"] = _binned_ratio(errors < t, valid, pair_bins,
                                                              num_bins)

    # Correspondence maps of the m fixed views' sparse keypoints over every test image.
    view_desc = encode_batched(encode, np.asarray(views["image"], np.float32))
    kp_desc = correspondence.template_keypoint_descriptors(view_desc, views["keypoints"],
                                                           stride=stride)
    m, n, _ = kp_desc.shape
    h, w = desc_test.shape[1:3]
    maps_fn = jax.jit(lambda q: correspondence.correspondence_maps(
        q, kp_desc, variant="softmax", temperature=temperature))
    peaks = np.zeros((n_img, m, n, 2), np.float32)
    js_sum, js_count = 0.0, 0
    sample_maps = None
    for start in range(0, n_img, 32):
        maps = np.asarray(maps_fn(jnp.asarray(desc_test[start:start + 32])), np.float64)
        maps = maps.reshape(-1, h * w, m, n).transpose(0, 2, 3, 1)       # (b, m, N, h*w)
        if sample_maps is None:
            sample_maps = maps[:3].reshape(-1, m, n, h, w)
        best = maps.argmax(-1)
        cell = np.stack([best % w, best // w], -1).astype(np.float32)
        peaks[start:start + len(maps)] = np.asarray(correspondence.grid_to_keypoints(cell, stride))
        for a in range(m):
            for b in range(a + 1, m):
                js = _js_bits(maps[:, a], maps[:, b])
                js_sum += float(js.sum())
                js_count += js.size
    query_kp = np.asarray(test["keypoints"][:n_img], np.float32)
    query_vis = np.asarray(test["keypoint_visible"][:n_img], bool)
    dist = peak_keypoint_distances(peaks, query_kp)                               # (B, m, N, N)
    hit, counted = identity_hits(dist, query_vis, np.asarray(views["keypoint_visible"], bool))
    id_hits, id_counts = hit.sum((1, 2)), counted.sum((1, 2))
    per_image.update(identity_hits=id_hits, identity_count=id_counts)
    lo, hi = _ratio_interval(id_hits, id_counts, seed, groups=groups)
    per_keypoint = hit.sum((0, 1)) / np.maximum(counted.sum((0, 1)), 1)
    metrics["keypoint_identity"] = {
        "value": float(id_hits.sum() / max(id_counts.sum(), 1)), "low": lo, "high": hi,
        "per_keypoint": {schema.names[k]: float(per_keypoint[k]) for k in range(n)}}

    view_gap = geometry.azimuth_gap(query_azimuth[:, None],
                                    np.asarray(views["angles"][:, 0])[None])      # (B, m)
    nearest_view = (np.arange(m)[None] == view_gap.argmin(1)[:, None])[:, :, None]
    near_hits = (hit & nearest_view).sum((1, 2))
    near_counts = (counted & nearest_view).sum((1, 2))
    per_image.update(identity_nearest_hits=near_hits, identity_nearest_count=near_counts)
    lo, hi = _ratio_interval(near_hits, near_counts, seed, groups=groups)
    metrics["keypoint_identity_nearest_view"] = {
        "value": float(near_hits.sum() / max(near_counts.sum(), 1)), "low": lo, "high": hi}
    view_bins = np.broadcast_to(gap_bins(view_gap)[:, :, None], hit.shape)
    metrics["identity_by_view_gap"] = _binned_ratio(hit, counted, view_bins, num_bins)

    nearest = nearest_keypoints(dist, query_vis)                       # (B, m, N)
    part = part_of(schema.part_groups, n)
    part_hit = (part[nearest] == part[None, None, :]) & counted
    part_hits = part_hit.sum((1, 2))
    per_image["part_hits"] = part_hits
    lo, hi = _ratio_interval(part_hits, id_counts, seed, groups=groups)
    metrics["part_identity"] = {"value": float(part_hits.sum() / max(id_counts.sum(), 1)),
                                "low": lo, "high": hi}
    confusion = np.zeros((n, n), np.int64)
    rows = np.broadcast_to(np.arange(n), counted.shape)[counted]
    np.add.at(confusion, (rows, nearest[counted]), 1)
    metrics["confusion"] = confusion.tolist()  # [template keypoint][nearest query keypoint]
    metrics["view_distinctness_js_bits"] = (float(js_sum / js_count) if js_count else None)
    metrics["num_views"] = int(m)
    per_image["sample_maps"] = sample_maps.astype(np.float32)
    return metrics, per_image


# (statistic in the metrics, its per-image hits and counts in per_image)
SPLIT_STATISTICS = {f"pck_{t:g}": (f"pck_{t:g}_hits", "pck_count") for t in PCK_THRESHOLDS}
SPLIT_STATISTICS["keypoint_identity"] = ("identity_hits", "identity_count")


def _pooled_ratio_of_splits(hits_a: np.ndarray, counts_a: np.ndarray, hits_b: np.ndarray,
                            counts_b: np.ndarray, seed: int, level: float = 0.95,
                            groups_a: np.ndarray | None = None,
                            groups_b: np.ndarray | None = None) -> dict[str, float]:
    """(sum(hits_a) / sum(counts_a)) / (sum(hits_b) / sum(counts_b)) over images (B_a,) and
    (B_b,) of two independent image sets, with a percentile-bootstrap interval that
    resamples each set's images (or, given its groups, whole objects) on its own."""
    hits_a, counts_a = bootstrap.group_sums(groups_a, hits_a, counts_a)
    hits_b, counts_b = bootstrap.group_sums(groups_b, hits_b, counts_b)
    def pooled(h, c, idx):
        return h[idx].sum(-1) / np.maximum(c[idx].sum(-1), 1e-12)

    def ratio(ia, ib, axis=-1):
        ia, ib = ia.astype(np.int64), ib.astype(np.int64)
        return pooled(hits_a, counts_a, ia) / np.maximum(pooled(hits_b, counts_b, ib), 1e-12)

    a_idx, b_idx = np.arange(len(hits_a)), np.arange(len(hits_b))
    value = float(ratio(a_idx, b_idx))
    if min(len(a_idx), len(b_idx)) < 2:
        return {"value": value, "low": float("nan"), "high": float("nan")}
    res = stats.bootstrap((a_idx, b_idx), ratio, paired=False, vectorized=True, axis=-1,
                          n_resamples=2000, confidence_level=level, method="percentile",
                          rng=np.random.default_rng(seed))
    return {"value": value, "low": float(res.confidence_interval.low),
            "high": float(res.confidence_interval.high)}


def split_summary(metrics: Mapping[str, Any], per_image: Mapping[str, np.ndarray],
                  base_per_image: Mapping[str, np.ndarray], seed: int) -> dict[str, Any]:
    """A shifted split's headline statistics (``SPLIT_STATISTICS``) from its
    ``evaluate_descriptors`` output, and each one's ratio to the in-family test split's
    (``base_per_image``: that split's per-image hits and counts) with a 95% interval."""
    out: dict[str, Any] = {"num_images": metrics["num_images"],
                           "num_points": metrics["num_points"]}
    for name, (hits, counts) in SPLIT_STATISTICS.items():
        out[name] = {k: metrics[name][k] for k in ("value", "low", "high")}
        out[f"{name}_ratio"] = _pooled_ratio_of_splits(
            np.asarray(per_image[hits]), np.asarray(per_image[counts]),
            np.asarray(base_per_image[hits]), np.asarray(base_per_image[counts]), seed,
            groups_a=bootstrap.known_groups(per_image.get("instance")),
            groups_b=bootstrap.known_groups(base_per_image.get("instance")))
    return out


def _format_by_split(metrics: Mapping[str, Any]) -> list[str]:
    by_split = metrics.get("by_split")
    if not by_split:
        return []
    lines = ["", "By test split: each statistic, and its ratio to the in-family test split "
             "(95% intervals resample each split's objects where it records them, else its "
             "images):", "",
             "| split | images | " + " | ".join(SPLIT_STATISTICS) + " | "
             + " | ".join(f"{k} ratio" for k in SPLIT_STATISTICS) + " |",
             "|---|---:|" + "---:|" * (2 * len(SPLIT_STATISTICS))]

    def cell(v):
        return f"{v['value']:.3f} [{v['low']:.3f}, {v['high']:.3f}]"

    base = "| test | {} | ".format(metrics["num_images"]) + " | ".join(
        cell(metrics[k]) for k in SPLIT_STATISTICS) + " |" + " |" * len(SPLIT_STATISTICS)
    lines.append(base)
    for split, s in by_split.items():
        lines.append(f"| {split} | {s['num_images']} | "
                     + " | ".join(cell(s[k]) for k in SPLIT_STATISTICS) + " | "
                     + " | ".join(cell(s[f"{k}_ratio"]) for k in SPLIT_STATISTICS) + " |")
    return lines


def format_markdown(metrics: Mapping[str, Any], title: str = "Descriptor report") -> str:
    over = ("images" if "num_instances" not in metrics else
            f"the {metrics['num_instances']} objects of the images")
    summary = (f"{metrics['num_images']} held-out test images, {metrics['num_points']} skeleton "
               f"points; {metrics['num_views']} template views. 95% bootstrap intervals over "
               f"{over}.")
    lines = [f"# {title}", "", summary, "", "| metric | value | 95% interval |", "|---|---:|---|"]
    for key, value in metrics.items():
        if isinstance(value, dict) and "value" in value:
            lines.append(f"| {key} | {value['value']:.3f} | [{value['low']:.3f}, "
                         f"{value['high']:.3f}] |")
    js = metrics.get("view_distinctness_js_bits")
    if js is not None:
        lines.append(f"| view distinctness (mean JS, bits) | {js:.3f} | |")
    per_kp = metrics["keypoint_identity"]["per_keypoint"]
    lines += ["", "Keypoint identity per keypoint:", "",
              "| keypoint | identity |", "|---|---:|"]
    lines += [f"| {name} | {v:.3f} |" for name, v in per_kp.items()]
    by_view = metrics.get("identity_by_view_gap")
    if by_view:
        edges = metrics["azimuth_gap_edges"]
        pck = metrics["pck_by_pair_gap"].get("8", [{"value": None, "count": 0}] * len(by_view))

        def cell(entry):
            return "" if entry["value"] is None else f"{entry['value']:.3f} ({entry['count']})"

        lines += ["", "By azimuth gap (degrees): keypoint identity between the query and a "
                  "template view; PCK@8 between the query and its partner render (counts in "
                  "brackets):", "", "| gap | keypoint identity | PCK@8 |", "|---|---:|---:|"]
        lines += [f"| {edges[b]:g}-{edges[b + 1]:g} | {cell(by_view[b])} | {cell(pck[b])} |"
                  for b in range(len(by_view))]
    lines += _format_by_split(metrics)
    return "\n".join(lines) + "\n"


def plot_limits(metrics: Mapping[str, Any], names: Sequence[str], path: Path) -> Path:
    """Left: keypoint identity against the query-to-view azimuth gap, and PCK@8 against the
    query-to-partner gap. Right: the confusion matrix, each row normalised (template keypoint
    -> the query keypoint nearest its map's peak)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = np.asarray(metrics["azimuth_gap_edges"])
    centres = 0.5 * (edges[:-1] + edges[1:])
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.4))
    curves = [("keypoint identity (query vs template view)", metrics["identity_by_view_gap"])]
    if "8" in metrics.get("pck_by_pair_gap", {}):
        curves.append(("PCK@8px (query vs partner render)", metrics["pck_by_pair_gap"]["8"]))
    for label, entries in curves:
        left.plot(centres, [np.nan if e["value"] is None else e["value"] for e in entries],
                  "o-", label=label)
    left.set_xlabel("azimuth gap (degrees)")
    left.set_ylabel("fraction")
    left.set_ylim(0, 1)
    left.set_xticks(edges)
    left.grid(alpha=0.3)
    left.legend(fontsize=8)
    confusion = np.asarray(metrics["confusion"], np.float64)
    confusion = confusion / np.maximum(confusion.sum(1, keepdims=True), 1)
    image = right.imshow(confusion, cmap="viridis", vmin=0, vmax=1)
    right.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    right.set_yticks(range(len(names)), names, fontsize=7)
    right.set_xlabel("query keypoint nearest the peak")
    right.set_ylabel("template keypoint")
    fig.colorbar(image, ax=right, shrink=0.8, label="fraction of peaks")
    fig.tight_layout()
    fig.savefig(path, dpi=90, format="png", bbox_inches="tight")
    plt.close(fig)
    return path


def plot_maps(images: np.ndarray, maps: np.ndarray, keypoints: np.ndarray,
              visible: np.ndarray, view_images: np.ndarray, keypoint_ids: Sequence[int],
              names: Sequence[str], path: Path) -> Path:
    """Rows: (test image, keypoint); columns: the m template views' maps over the image.

    One colour scale for the whole figure (square-root, a colour bar on the right); the true
    keypoint in the test image is a white cross where it is visible.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import PowerNorm

    n_img, m = maps.shape[0], maps.shape[1]
    rows = [(i, k) for i in range(n_img) for k in keypoint_ids]
    vmax = max(float(maps[:, :, list(keypoint_ids)].max()), 1e-12)
    # One scale for all maps; the square-root norm keeps flat maps visible beside peaked ones.
    norm = PowerNorm(0.5, vmin=0.0, vmax=vmax)
    fig, axes = plt.subplots(len(rows) + 1, m, figsize=(2.0 * m + 1.0, 2.0 * (len(rows) + 1)),
                             squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for v in range(m):
        axes[0, v].imshow(np.clip(view_images[v], 0, 1))
        axes[0, v].set_title(f"template view {v + 1}", fontsize=8)
    size = images.shape[1]
    artist = None
    for r, (i, k) in enumerate(rows, start=1):
        for v in range(m):
            ax = axes[r, v]
            ax.imshow(np.clip(images[i], 0, 1))
            artist = ax.imshow(maps[i, v, k], cmap="magma", alpha=0.6, norm=norm,
                               extent=(0, size, size, 0), interpolation="nearest")
            if visible[i, k]:
                ax.plot(keypoints[i, k, 0], keypoints[i, k, 1], "wx", ms=7, mew=2)
            if v == 0:
                ax.set_title(f"image {i}: {names[k]}", fontsize=7, loc="left")
    fig.colorbar(artist, ax=axes[1:].ravel().tolist(), shrink=0.6,
                 label="map probability (square-root scale)")
    fig.savefig(path, dpi=90, format="png")
    plt.close(fig)
    return path


def write_descriptor_report(out_dir: str | Path, metrics: Mapping[str, Any],
                            per_image: Mapping[str, np.ndarray], *, test: Mapping[str, np.ndarray],
                            views: Mapping[str, np.ndarray], category: str,
                            split_per_image: Mapping[str, Mapping[str, np.ndarray]] | None = None
                            ) -> Path:
    """Write report.json, report.md, per_image.npz, maps.png and limits.png (identity by
    azimuth gap and the confusion matrix) under ``out_dir``, and ``per_image_<split>.npz``
    for each shifted split in ``split_per_image`` (for paired comparisons across runs)."""
    out = Path(out_dir)
    atomic.write_json(out / "report.json", metrics, indent=2, sort_keys=True)
    atomic.write_text(out / "report.md", format_markdown(metrics))
    for name, arrays in {"per_image": per_image, **{
            f"per_image_{split}": v for split, v in (split_per_image or {}).items()}}.items():
        atomic.save_npz(out / f"{name}.npz",
                        {k: v for k, v in arrays.items() if k != "sample_maps"})
    schema = get_schema(category)
    maps = per_image["sample_maps"]
    shown = [k for k in (0, 2, 8) if k < schema.num_keypoints] or [0]
    atomic.write_atomic(out / "maps.png", lambda p: plot_maps(
        np.asarray(test["image"][:maps.shape[0]]), maps,
        np.asarray(test["keypoints"][:maps.shape[0]]),
        np.asarray(test["keypoint_visible"][:maps.shape[0]], bool),
        np.asarray(views["image"]), shown, schema.names, p))
    if "confusion" in metrics:
        atomic.write_atomic(out / "limits.png", lambda p: plot_limits(metrics, schema.names, p))
    return out


def evaluate_descriptor_workdir(config, workdir: str | Path, data, graphdef, state
                                ) -> dict[str, Any]:
    """Score a trained stage-1 encoder (its graphdef and train state) on the test split and
    write ``<workdir>/descriptor_report``; returns the metrics (as written to report.json)."""
    from flax import nnx

    @jax.jit
    def encode(images):
        return nnx.merge(graphdef, state.params, state.rest)(images)

    return score_encoder(config, workdir, data, encode)


def score_encoder(config, workdir: str | Path, data, encode: Callable[[jax.Array], jax.Array]
                  ) -> dict[str, Any]:
    """``evaluate_descriptor_workdir`` for any encode function: images (B, H, W, 3) ->
    unit-norm descriptor maps (B, h, w, d). The test split, and each shifted split of the
    data (``data.extra``) summarised under ``metrics["by_split"]`` (``split_summary``)."""
    from mvkp_jax.models.encoder import DescriptorEncoder

    def evaluate(split: str):
        return evaluate_descriptors(
            encode, data.split_arrays(split), data.template_pool, data.template_views,
            category=str(config.category), stride=DescriptorEncoder.stride,
            temperature=float(config.model.correspondence.temperature), seed=int(config.seed))

    test = data.split_arrays("test")
    metrics, per_image = evaluate("test")
    shifted = {split: evaluate(split) for split in data.extra}
    if shifted:
        metrics["by_split"] = {split: split_summary(*result, per_image, int(config.seed))
                               for split, result in shifted.items()}
    write_descriptor_report(wd.descriptor_report_dir(workdir), metrics, per_image, test=test,
                            views=data.template_views, category=str(config.category),
                            split_per_image={s: r[1] for s, r in shifted.items()})
    return metrics
