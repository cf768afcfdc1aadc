"""Viewpoint metrics: geodesic error, MedErr, Acc_theta and its curve, and AVP-n.

The pose convention comes from ``geometry``; docs/method.md section 6 defines the protocol.

Example:
  >>> errs = pose_errors_deg(np.array([[30.0, 10.0, 0.0]]), np.array([[0.0, 10.0, 0.0]]))
  >>> m = viewpoint_metrics(errs)  # {"med_err": ..., "acc_pi_6": ..., "acc_curve": ...}
"""

from __future__ import annotations

import dataclasses
from collections.abc import Hashable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from mvkp_jax import geometry

# Acc_theta thresholds reported in the literature (pi/6, pi/8, pi/12), in degrees.
ACC_THRESHOLDS_DEG = {"acc_pi_6": 30.0, "acc_pi_8": 22.5, "acc_pi_12": 15.0}


def _rotations(name: str, value: ArrayLike) -> np.ndarray:
    r = np.asarray(value, dtype=np.float64)
    if r.ndim < 2 or r.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3); got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{name} must be finite; got non-finite entries")
    return r


def geodesic_distance_deg(R1: ArrayLike, R2: ArrayLike) -> np.ndarray:
    """Angle of the relative rotation ``R1^T R2`` in degrees, in [0, 180].

    ``arccos(clip((trace(R1^T R2) - 1) / 2, -1, 1))``, which equals
    ``||logm(R1^T R2)||_F / sqrt(2)``. Float64 arccos resolves about 1e-6 degrees next to
    0 and 180 (arccos of 1 - eps); irrelevant at metric thresholds.

    Args:
      R1, R2: (..., 3, 3) rotations, broadcast against each other.
    Returns:
      (...) distances in degrees.
    """
    r1 = _rotations("R1", R1)
    r2 = _rotations("R2", R2)
    # trace(R1^T R2) = sum_ij R1_ij R2_ij, without forming the product.
    trace = np.sum(r1 * r2, axis=(-2, -1))
    return np.rad2deg(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def _angles(name: str, value: ArrayLike) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (B, 3) (azimuth, elevation, tilt); got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite; got non-finite angles")
    return a


def pose_errors_deg(
    pred_angles: ArrayLike, gt_angles: ArrayLike, *, legacy_sqrt2: bool = False
) -> np.ndarray:
    """Geodesic pose error per sample.

    Args:
      pred_angles, gt_angles: (B, 3) azimuth, elevation, tilt in degrees (``geometry``).
      legacy_sqrt2: WRONG on purpose; only for comparing with old published numbers.
        Render-for-CNN's MATLAB script (copied by the paper's authors) scores
        ``norm(logm(R1' * R2)) / sqrt(2)`` with MATLAB's default spectral 2-norm. The log
        of a rotation by theta is a skew matrix with singular values (theta, theta, 0), so
        its 2-norm is already theta and the division (meant for the Frobenius norm) returns
        theta / sqrt(2): a 30 degree error scores 21.2, and its "Acc_pi/6" is really
        accuracy at 42.4 degrees. This mode returns exactly that closed form.
    Returns:
      (B,) errors in degrees.
    """
    pred = _angles("pred_angles", pred_angles)
    gt = _angles("gt_angles", gt_angles)
    if pred.shape != gt.shape:
        raise ValueError(f"pred_angles {pred.shape} and gt_angles {gt.shape} differ in shape")
    err = geodesic_distance_deg(
        geometry.rotation_matrix(*pred.T), geometry.rotation_matrix(*gt.T)
    )
    return err / np.sqrt(2.0) if legacy_sqrt2 else err


def symmetric_pose_errors_deg(pred_angles: ArrayLike, gt_angles: ArrayLike,
                              symmetry_orders: ArrayLike) -> np.ndarray:
    """Geodesic error to the nearest pose that looks the same as the label.

    For a model with rotational symmetry about its up axis (a backless square stool: order
    4) every azimuth ``geometry.azimuth_symmetry_offsets`` away from the label is an equally
    true answer; this is the smallest ``pose_errors_deg`` over them (the BOP benchmark's
    treatment of symmetric objects). Order 1 gives ``pose_errors_deg`` exactly.

    Args:
      pred_angles, gt_angles: (B, 3) degrees.
      symmetry_orders: (B,) ints, each image's model's order (0: continuous).
    Returns:
      (B,) errors in degrees, each <= the plain geodesic error.
    """
    pred = _angles("pred_angles", pred_angles)
    gt = _angles("gt_angles", gt_angles)
    orders = np.asarray(symmetry_orders)
    if pred.shape != gt.shape or orders.shape != pred.shape[:1]:
        raise ValueError(f"pred_angles {pred.shape}, gt_angles {gt.shape} and symmetry_orders "
                         f"{orders.shape} must be (B, 3), (B, 3) and (B,)")
    out = pose_errors_deg(pred, gt)
    for order in np.unique(orders):
        if order == 1:
            continue
        rows = np.flatnonzero(orders == order)
        for offset in geometry.azimuth_symmetry_offsets(int(order))[1:]:
            turned = gt[rows] + np.array([offset, 0.0, 0.0])
            out[rows] = np.minimum(out[rows], pose_errors_deg(pred[rows], turned))
    return out


def azimuth_offsets_deg(pred_angles: ArrayLike, gt_angles: ArrayLike) -> np.ndarray:
    """Predicted minus true azimuth, wrapped to [-180, 180) degrees.

    Args:
      pred_angles, gt_angles: (B, 3) azimuth, elevation, tilt in degrees.
    Returns:
      (B,) signed offsets in degrees.
    """
    pred = _angles("pred_angles", pred_angles)
    gt = _angles("gt_angles", gt_angles)
    if pred.shape != gt.shape:
        raise ValueError(f"pred_angles {pred.shape} and gt_angles {gt.shape} differ in shape")
    return np.mod(pred[:, 0] - gt[:, 0] + 180.0, 360.0) - 180.0


# The error modes of ``azimuth_error_modes``, in order. A failure (geodesic error >= pi/6)
# whose azimuth offset is below NEAR_DEG is "near" (elevation, tilt or a near miss); the others
# are whole-turn failures, named by the first rule that holds: the depth-reversal twin (azimuth
# within WINDOW_DEG of 180 - a, the pose whose mirror image looks alike under near-orthographic
# projection), an exact quarter turn (offset within WINDOW_DEG of +-90), an exact half turn
# (within WINDOW_DEG of 180), else the rest of its quarter-turn (45-135) or half-turn bin.
ERROR_MODES = ("correct", "failed_near", "failed_depth_reversal", "failed_quarter_exact",
               "failed_quarter_other", "failed_half_exact", "failed_half_other")
FAILURE_MODES = ERROR_MODES[1:]
# The modes that the whole-turn target counts: a model that has no cue of the object's front.
WHOLE_TURN_MODES = ("failed_depth_reversal", "failed_quarter_exact", "failed_half_exact")
NEAR_DEG = 45.0
WINDOW_DEG = 20.0
# Offsets at which a random prediction's mode is integrated (half-degree midpoints).
_CHANCE_OFFSETS = np.arange(-180.0, 180.0, 0.5) + 0.25


def _failure_mode_index(offsets: np.ndarray, true_azimuth: np.ndarray) -> np.ndarray:
    """Index into ``FAILURE_MODES`` of failures at signed azimuth ``offsets`` (any shape)
    whose true azimuth is ``true_azimuth`` (broadcast against it), by the rules above."""
    mag = np.abs(offsets)
    twin = geometry.azimuth_gap(true_azimuth + offsets, 180.0 - true_azimuth) <= WINDOW_DEG
    quarter = mag < 135.0
    rules = [mag < NEAR_DEG, twin, np.abs(mag - 90.0) <= WINDOW_DEG,
             quarter, mag >= 180.0 - WINDOW_DEG]
    # np.select takes the first rule that holds; what none takes is the half turn's rest.
    return np.select(rules, [0, 1, 2, 3, 4], default=5)


def azimuth_error_modes(pred_angles: ArrayLike, gt_angles: ArrayLike) -> dict[str, object]:
    """How the images split into the correct ones (geodesic error below pi/6) and the
    failure modes ``FAILURE_MODES`` by their azimuth offset (rules in ``ERROR_MODES``' comment).
    Whole-turn confusions are what a model with no cue of the object's front makes, and the
    depth-reversal twin what one that confuses left and right parts makes, so they tell shape
    and symmetry errors from imprecision.

    Each failure mode comes with its chance rate: the fraction of the images that would fall
    in it if every failed image had kept its true azimuth but got a uniformly random azimuth
    offset (per image, the share of the circle the rules give that mode, averaged). A mode far
    above its chance rate is a systematic confusion.

    Args:
      pred_angles, gt_angles: (B, 3) degrees, B >= 1.
    Returns:
      {"n": B, each of ``ERROR_MODES``: its fraction of the B images (they sum to 1),
       "whole_turn": the sum over ``WHOLE_TURN_MODES``, "chance": {each failure mode and
       "whole_turn": its chance fraction of the B images (the failure modes' sum to the failed
       fraction)}}.
    """
    offsets = azimuth_offsets_deg(pred_angles, gt_angles)
    if not offsets.size:
        raise ValueError("azimuth_error_modes needs at least one image")
    true_az = _angles("gt_angles", gt_angles)[:, 0]
    failed = pose_errors_deg(pred_angles, gt_angles) >= ACC_THRESHOLDS_DEG["acc_pi_6"]
    mode = _failure_mode_index(offsets, true_az)
    out: dict[str, object] = {"n": int(offsets.size), "correct": float(np.mean(~failed))}
    for k, name in enumerate(FAILURE_MODES):
        out[name] = float(np.mean(failed & (mode == k)))
    out["whole_turn"] = float(sum(out[m] for m in WHOLE_TURN_MODES))
    random_modes = _failure_mode_index(_CHANCE_OFFSETS[None, :], true_az[failed][:, None])
    chance = {name: float(np.sum(random_modes == k) / (_CHANCE_OFFSETS.size * offsets.size))
              for k, name in enumerate(FAILURE_MODES)}
    chance["whole_turn"] = float(sum(chance[m] for m in WHOLE_TURN_MODES))
    out["chance"] = chance
    return out


def viewpoint_metrics(
    errors_deg: ArrayLike, thresholds_deg: ArrayLike | None = None
) -> dict[str, object]:
    """MedErr, Acc_pi/6, Acc_pi/8, Acc_pi/12 and the Acc-vs-theta curve.

    Acc_theta is the fraction of errors strictly below theta.

    Args:
      errors_deg: (B,) (or any shape, flattened) non-negative errors in degrees.
      thresholds_deg: (T,) curve abscissae in degrees; default 0, 1, ..., 180.
    Returns:
      JSON-serialisable dict: ``med_err``, ``acc_pi_6``, ``acc_pi_8``, ``acc_pi_12`` (floats),
      ``n`` (int) and ``acc_curve = {"theta_deg": [T floats], "acc": [T floats]}``.
    """
    err = np.asarray(errors_deg, dtype=np.float64).ravel()
    if err.size == 0:
        raise ValueError("errors_deg is empty; need at least one error")
    if not np.all(np.isfinite(err)):
        raise ValueError(f"errors_deg has {int(np.sum(~np.isfinite(err)))} non-finite values")
    if thresholds_deg is None:
        theta = np.arange(181, dtype=np.float64)
    else:
        theta = np.asarray(thresholds_deg, dtype=np.float64).ravel()
        if theta.size == 0 or not np.all(np.isfinite(theta)):
            raise ValueError("thresholds_deg must be a non-empty list of finite degrees")
    sorted_err = np.sort(err)
    # Count of errors strictly below each threshold.
    below = np.searchsorted(sorted_err, theta, side="left")
    out: dict[str, object] = {"med_err": float(np.median(err))}
    for key, t in ACC_THRESHOLDS_DEG.items():
        out[key] = float(np.mean(err < t))
    out["n"] = int(err.size)
    out["acc_curve"] = {
        "theta_deg": [float(t) for t in theta],
        "acc": [float(c) / err.size for c in below],
    }
    return out


def format_metrics_table(metrics_by_name: Mapping[str, Mapping[str, object]]) -> str:
    """Markdown table, one row per name, of ``viewpoint_metrics`` outputs.

    Columns: MedErr (degrees), Acc_pi/6, Acc_pi/8, Acc_pi/12, n.
    """
    keys = ("med_err", "acc_pi_6", "acc_pi_8", "acc_pi_12", "n")
    lines = [
        "| name | MedErr | Acc_pi/6 | Acc_pi/8 | Acc_pi/12 | n |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, m in metrics_by_name.items():
        missing = [k for k in keys if k not in m]
        if missing:
            raise ValueError(f"metrics for {name!r} lack {missing}; pass viewpoint_metrics output")
        lines.append(
            f"| {name} | {float(m['med_err']):.2f} | {float(m['acc_pi_6']):.3f} "
            f"| {float(m['acc_pi_8']):.3f} | {float(m['acc_pi_12']):.3f} | {int(m['n'])} |"
        )
    return "\n".join(lines)


# ----------------------------------------------------------------------------- AVP-n


def azimuth_view_bin(azimuth_deg: ArrayLike, n: int) -> np.ndarray:
    """Index of the azimuth bin for AVP-n: n bins of 360/n degrees centred on 0.

    Bin 0 covers [-180/n, 180/n), bin k covers [(k - 1/2) 360/n, (k + 1/2) 360/n) modulo 360
    (as in Pascal3D+'s evaluation code).

    Args:
      azimuth_deg: degrees, any shape.
      n: number of views (>= 1).
    Returns:
      int64 indices in [0, n), same shape as ``azimuth_deg``.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n (number of views) must be a positive integer; got {n!r}")
    n = int(n)
    a = np.asarray(azimuth_deg, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError("azimuth_deg must be finite")
    width = 360.0 / n
    # np.mod can round up to exactly 360.0, which the final modulo folds back to bin 0.
    shifted = np.mod(a + width / 2.0, 360.0)
    return np.floor(shifted / width).astype(np.int64) % n


def voc_average_precision(recall: ArrayLike, precision: ArrayLike) -> float:
    """PASCAL VOC 2010+ average precision: area under the monotone precision envelope.

    The envelope at recall r is the maximum precision at any recall >= r; the area is summed
    over the points where recall changes (no 11-point sampling).

    Args:
      recall: (K,) non-decreasing recall of the ranked list's first k detections.
      precision: (K,) precision (or view precision) at the same ranks.
    Returns:
      AP in [0, 1].
    """
    rec = np.asarray(recall, dtype=np.float64).ravel()
    prec = np.asarray(precision, dtype=np.float64).ravel()
    if rec.shape != prec.shape:
        raise ValueError(f"recall {rec.shape} and precision {prec.shape} differ in shape")
    if not (np.all(np.isfinite(rec)) and np.all(np.isfinite(prec))):
        raise ValueError("recall and precision must be finite")
    if np.any(np.diff(rec) < 0):
        raise ValueError("recall must be non-decreasing (ranked detections)")
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[0.0], prec, [0.0]])
    envelope = np.maximum.accumulate(mpre[::-1])[::-1]
    step = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[step + 1] - mrec[step]) * envelope[step + 1]))


def _box(value: Sequence[float]) -> tuple[float, float, float, float]:
    box = tuple(float(v) for v in value)
    if len(box) != 4 or not np.all(np.isfinite(box)):
        raise ValueError(f"box must be 4 finite numbers (x1, y1, x2, y2); got {value!r}")
    if box[2] < box[0] or box[3] < box[1]:
        raise ValueError(f"box must have x2 >= x1 and y2 >= y1; got {value!r}")
    return box  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class Detection:
    """One scored detection with its predicted azimuth.

    Attributes:
      image_id: any hashable key shared with the image's ``GroundTruth`` entries.
      box: (x1, y1, x2, y2) pixels; see ``average_viewpoint_precision`` for the +1 rule.
      score: confidence; higher ranks first.
      azimuth: predicted azimuth in degrees (``geometry`` convention).
    """

    image_id: Hashable
    box: tuple[float, float, float, float]
    score: float
    azimuth: float

    def __post_init__(self):
        object.__setattr__(self, "box", _box(self.box))
        if not (np.isfinite(self.score) and np.isfinite(self.azimuth)):
            raise ValueError(f"Detection score and azimuth must be finite; got {self!r}")


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """One annotated object: box, azimuth in degrees and the VOC ``difficult`` flag."""

    image_id: Hashable
    box: tuple[float, float, float, float]
    azimuth: float
    difficult: bool = False

    def __post_init__(self):
        object.__setattr__(self, "box", _box(self.box))
        if not np.isfinite(self.azimuth):
            raise ValueError(f"GroundTruth azimuth must be finite; got {self!r}")


def _iou(box: np.ndarray, boxes: np.ndarray, plus_one: float) -> np.ndarray:
    """IoU of one (4,) box with (G, 4) boxes -> (G,)."""
    iw = np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]) + plus_one
    ih = np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]) + plus_one
    inter = np.clip(iw, 0.0, None) * np.clip(ih, 0.0, None)

    def area(b: np.ndarray) -> np.ndarray:
        return (b[..., 2] - b[..., 0] + plus_one) * (b[..., 3] - b[..., 1] + plus_one)

    return inter / (area(box) + area(boxes) - inter)


def average_viewpoint_precision(
    detections: Sequence[Detection],
    ground_truth: Sequence[GroundTruth],
    num_views: int,
    iou_threshold: float = 0.5,
    *,
    voc_plus_one: bool = True,
) -> dict[str, float | int]:
    """Detection AP and AVP-n (Pascal3D+ joint detection and viewpoint protocol).

    Detections are ranked by score (ties keep input order). As in the VOC devkit, each is
    compared with its highest-IoU ground-truth box in the same image: with IoU >=
    ``iou_threshold`` it is ignored if that box is difficult, a true positive if the box is
    not yet matched (it then becomes matched), otherwise a false positive (a duplicate);
    below the threshold it is a false positive. A true positive is view-correct when its
    azimuth falls in the same ``azimuth_view_bin`` as the box's. With recall = TP / (number
    of non-difficult boxes), AP is ``voc_average_precision(recall, TP / (TP + FP))`` and
    AVP is ``voc_average_precision(recall, view-correct TP / (TP + FP))``.

    Args:
      detections: scored detections of one class.
      ground_truth: annotated objects of that class in the evaluated images.
      num_views: n of AVP-n (4, 8, 16, 24 in the literature).
      iou_threshold: minimum IoU for a match.
      voc_plus_one: boxes are inclusive pixel indices as in VOC / Pascal3D+ annotations, so
        width = x2 - x1 + 1; False for continuous coordinates (width = x2 - x1).
    Returns:
      ``ap``, ``avp`` (floats), ``num_views``, ``num_positives`` (non-difficult boxes) and
      ``num_detections`` (ints).
    """
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold must lie in (0, 1]; got {iou_threshold}")
    positives = sum(not g.difficult for g in ground_truth)
    if positives == 0:
        raise ValueError("ground_truth has no non-difficult boxes; recall is undefined")
    plus_one = 1.0 if voc_plus_one else 0.0
    per_image: dict[Hashable, list[GroundTruth]] = {}
    for g in ground_truth:
        per_image.setdefault(g.image_id, []).append(g)
    boxes = {k: np.array([g.box for g in v]) for k, v in per_image.items()}
    view = {k: azimuth_view_bin([g.azimuth for g in v], num_views) for k, v in per_image.items()}
    difficult = {k: np.array([g.difficult for g in v]) for k, v in per_image.items()}
    matched = {k: np.zeros(len(v), dtype=bool) for k, v in per_image.items()}

    order = np.argsort([-d.score for d in detections], kind="stable")
    tp, fp, tp_view = [], [], []
    for i in order:
        det = detections[i]
        is_tp = is_fp = is_view = False
        if det.image_id in boxes:
            iou = _iou(np.array(det.box), boxes[det.image_id], plus_one)
            j = int(np.argmax(iou))
            if iou[j] < iou_threshold:
                is_fp = True
            elif difficult[det.image_id][j]:
                continue  # neither TP nor FP: it does not enter the ranked list
            elif matched[det.image_id][j]:
                is_fp = True
            else:
                matched[det.image_id][j] = True
                is_tp = True
                is_view = azimuth_view_bin(det.azimuth, num_views) == view[det.image_id][j]
        else:
            is_fp = True
        tp.append(is_tp)
        fp.append(is_fp)
        tp_view.append(bool(is_view))

    ctp, cfp, cview = (np.cumsum(np.asarray(x, dtype=np.float64)) for x in (tp, fp, tp_view))
    recall = ctp / positives
    ranked = ctp + cfp  # >= 1 at every rank: ignored detections never enter the list
    return {
        "ap": voc_average_precision(recall, ctp / ranked),
        "avp": voc_average_precision(recall, cview / ranked),
        "num_views": int(num_views),
        "num_positives": int(positives),
        "num_detections": len(detections),
    }


def chance_metrics(gt_angles: ArrayLike, num_azimuths: int = 720) -> dict[str, float]:
    """What a guess scores that knows elevation and tilt but draws the azimuth at random.

    Every test pose is scored against the same pose at ``num_azimuths`` evenly spaced
    azimuth offsets (the expectation over a uniform azimuth). Such a pair differs by a
    rotation about the object's up axis, so the error is the offset itself: Acc_theta =
    theta / 180 deg and MedErr = 90 deg; computing it through ``pose_errors_deg`` keeps the
    figure tied to the metric's own convention. The offsets sit at odd quarter degrees (for
    the default 720), so none falls on a threshold, where rounding would decide the count.

    Args:
      gt_angles: (B, 3) azimuth, elevation, tilt in degrees.
    Returns:
      ``med_err``, ``acc_pi_6``, ``acc_pi_8``, ``acc_pi_12`` of that guess.
    """
    gt = _angles("gt_angles", gt_angles)
    offsets = (np.arange(num_azimuths) + 0.5) * 360.0 / num_azimuths
    guess = np.repeat(gt, num_azimuths, axis=0)
    guess[:, 0] = (guess[:, 0] + np.tile(offsets, len(gt))) % 360.0
    m = viewpoint_metrics(pose_errors_deg(guess, np.repeat(gt, num_azimuths, axis=0)))
    return {k: m[k] for k in ("med_err", *ACC_THRESHOLDS_DEG)}
