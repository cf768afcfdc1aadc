"""Scoring of predictions: viewpoint errors and metrics (stage 2, the baseline, evaluation)
and nearest-neighbour correspondence errors and PCK (stage 1)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mvkp_jax.batching import map_batches
from mvkp_jax.bootstrap import known_groups, metric_intervals
from mvkp_jax.correspondence import grid_to_keypoints, keypoints_to_grid
from mvkp_jax.decoding import decode_angles
from mvkp_jax.geometry import PoseBins
from mvkp_jax.metrics import pose_errors_deg, symmetric_pose_errors_deg, viewpoint_metrics


def predict_angles(logits_fn: Callable[[jax.Array], Mapping[str, jax.Array]],
                   images: np.ndarray, bins: PoseBins, *, batch_size: int = 32,
                   method: str = "soft") -> tuple[np.ndarray, np.ndarray]:
    """Run ``logits_fn`` (jitted, images -> logits) over ``images`` (N, H, W, 3) in batches.

    The last batch is padded to ``batch_size`` so the function compiles once.
    Returns angles (N, 3) degrees and confidences (N,).
    """
    return map_batches(lambda x: tuple(decode_angles(logits_fn(x), bins, method=method)),
                       images, batch_size)


def score_predictions(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, dict]:
    """Geodesic errors (N,) and ``viewpoint_metrics`` of predicted vs true (N, 3) angles."""
    errors = pose_errors_deg(pred, true)
    return errors, viewpoint_metrics(errors)


def nearest_neighbour_errors(desc1: jax.Array, desc2: jax.Array, points1: jax.Array,
                             points2: jax.Array, *, stride: int) -> jax.Array:
    """Pixel distance between the true match and the nearest-neighbour match.

    For each point p of image 1 its descriptor (the cell under it) is matched against every
    cell of image 2; the error is the distance from that cell's centre to ``points2[p]``.

    Args:
      desc1, desc2: (B, h, w, d) descriptor maps.
      points1, points2: (B, P, 2) corresponding points in input pixels.
    Returns:
      (B, P) errors in input pixels.
    """
    b, h, w, d = desc1.shape
    grid = jnp.round(keypoints_to_grid(points1, stride))
    cols = jnp.clip(grid[..., 0], 0, w - 1).astype(jnp.int32)
    rows = jnp.clip(grid[..., 1], 0, h - 1).astype(jnp.int32)
    f1 = desc1[jnp.arange(b)[:, None], rows, cols]                      # (B, P, d)
    sim = jnp.einsum("bpd,bqd->bpq", f1, desc2.reshape(b, h * w, d))
    best = jnp.argmax(sim, axis=-1)
    cell = jnp.stack([best % w, best // w], axis=-1).astype(jnp.float32)
    return jnp.linalg.norm(grid_to_keypoints(cell, stride) - points2, axis=-1)


def pck(errors: np.ndarray, valid: np.ndarray, thresholds: Sequence[float]) -> dict[str, float]:
    """Fraction of valid points with error below each threshold: {"pck_<t>": value}."""
    e = np.asarray(errors)[np.asarray(valid, bool)]
    if e.size == 0:
        raise ValueError("no valid correspondences to score")
    return {f"pck_{t:g}": float(np.mean(e < t)) for t in thresholds}


PredictFn = Callable[[np.ndarray], Mapping[str, np.ndarray]]


def evaluate(predict_fn: PredictFn, arrays: Mapping[str, np.ndarray], *,
             intervals: bool = False) -> tuple[dict[str, np.ndarray], dict]:
    """Score ``predict_fn`` on one split: validation during training and test alike.

    Args:
      predict_fn: images (B, H, W, 3) -> {"angles": (B, 3) degrees, and any per-image
        extras, e.g. "confidence" (B,)}.
      arrays: the split as one batch: "image" (B, H, W, 3) and true "angles" (B, 3); where
        it has "instance" (B,), the object each image shows.
      intervals: add ``metrics["ci95"]``, 95% bootstrap intervals of MedErr and Acc_pi/6, pi/8
        and pi/12, resampling instances where known (``bootstrap``: views of one object are
        not independent draws), else images; ``metrics["ci95_resampled"]`` says which.
    Returns:
      (predictions, metrics): predictions {"predicted", "true" (B, 3), "error_deg" (B,),
      "instance" (B,) where known, and the extras}; metrics ``viewpoint_metrics`` of the
      geodesic errors, with ``n_instances`` where known.
    """
    out = dict(predict_fn(arrays["image"]))
    pred = np.asarray(out.pop("angles"))
    errors, metrics = score_predictions(pred, arrays["angles"])
    predictions = {"predicted": pred, "true": np.asarray(arrays["angles"]), "error_deg": errors}
    groups = None
    if "instance" in arrays:
        predictions["instance"] = np.asarray(arrays["instance"])
        groups = known_groups(predictions["instance"])  # None on real photographs
        if groups is not None:
            metrics["n_instances"] = int(np.unique(groups).size)
    if intervals and errors.size > 1:
        metrics.update(_intervals(errors, groups))
    return {**predictions, **out}, metrics


def _intervals(errors: np.ndarray, groups: np.ndarray | None) -> dict:
    """``ci95`` (the metric_intervals) and ``ci95_resampled`` ("instances", or "images" where
    ``groups`` is None)."""
    ci = metric_intervals(errors, groups=groups)
    return {"ci95": {key: list(v) for key, v in ci.items()},
            "ci95_resampled": "images" if groups is None else "instances"}


SAME_ANGLES_ATOL_DEG = 1e-3


def same_images(true_a: np.ndarray, true_b: np.ndarray) -> bool:
    """Whether two (B, 3) arrays of true angles (degrees) are those of the same images, in
    order. Both are copies of one annotation array, so the tolerance only absorbs a float32
    round trip."""
    true_a, true_b = np.asarray(true_a), np.asarray(true_b)
    return true_a.shape == true_b.shape and np.allclose(true_a, true_b,
                                                        atol=SAME_ANGLES_ATOL_DEG)


def paired_groups(predictions: Mapping[str, Mapping[str, np.ndarray]]) -> np.ndarray | None:
    """The (B,) object ids by which to resample paired comparisons of several runs'
    per-image errors (``bootstrap``); None to resample images.

    ``predictions`` maps a run's name to its per-image arrays (``workdir.load_predictions``).
    Every run must have scored the same images in the same order: equal "true" angles
    (``same_images``), and equal "instance" ids among the runs that carry them. Runs written
    before 2026-12-22 carry no ids; the true angles tie them to the same images, so the ids
    of the other runs hold for them too. None when no run carries ids, or the ids name no
    object (real photographs, instance -1) or only one.

    Raises:
      ValueError: naming the first run that scored other images than the first run.
    """
    if not predictions:
        raise ValueError("no runs to pair")
    first_name, first = next(iter(predictions.items()))
    ids = next((p["instance"] for p in predictions.values() if "instance" in p), None)
    for name, p in predictions.items():
        if not same_images(p["true"], first["true"]) or (
                "instance" in p and not np.array_equal(p["instance"], ids)):
            raise ValueError(f"{name} was scored on other images than {first_name} "
                             "(their true angles or instance ids differ), so their errors "
                             "cannot be paired: the runs must share one data set (data.root)")
    return None if ids is None else known_groups(np.asarray(ids))


def symmetry_aware_scores(predictions: Mapping[str, np.ndarray], orders: np.ndarray
                          ) -> tuple[np.ndarray, dict]:
    """Score ``evaluate``'s predictions up to each model's symmetry about its up axis.

    Args:
      predictions: with "predicted" and "true" (B, 3) degrees, and "instance" (B,) where known.
      orders: (B,) each image's model's symmetry order (``shapes.symmetry``; 1: none).
    Returns:
      the errors (B,) (``metrics.symmetric_pose_errors_deg``) and their MedErr, Acc at pi/6,
      pi/8, pi/12 with 95% bootstrap intervals (as ``evaluate``'s), plus
      ``symmetric_fraction`` (the images whose model has a symmetry) and ``by_order`` (image
      counts).
    """
    orders = np.asarray(orders, np.int64)
    errors = symmetric_pose_errors_deg(predictions["predicted"], predictions["true"], orders)
    full = viewpoint_metrics(errors)
    m = {k: full[k] for k in ("med_err", "acc_pi_6", "acc_pi_8", "acc_pi_12", "n")}
    if errors.size > 1:
        m.update(_intervals(errors, predictions.get("instance")))
    m["symmetric_fraction"] = float(np.mean(orders != 1))
    m["by_order"] = {str(int(o)): int(np.sum(orders == o)) for o in np.unique(orders)}
    return errors, m
