"""Evaluation of a trained workdir: metrics, report.json / report.md and plots.

Writes ``<workdir>/report/``: ``report.json`` (MedErr, Acc at pi/6, pi/8, pi/12, the
Acc-theta curve, per class, plus the legacy sqrt(2) scores for comparison with old papers,
and the confidence's calibration: ECE and accuracy vs coverage), ``report.md``,
``test_predictions.npz`` (per image: predicted and true angles, geodesic error, calibrated and
raw confidence; paired comparisons between runs read it) and PNGs: the Acc-theta curve to 180
degrees, the best and worst test predictions, the reliability diagram with accuracy vs
coverage, the azimuth offsets of every scored split (``azimuth_offsets.png``: quarter-turn and
half-turn confusions show as peaks) and (for the method) correspondence maps drawn over test
images as in the paper's Figure 2a, with the true keypoint marked. MedErr and Acc_pi/6 come
with 95% bootstrap intervals; each split's failures are split into error modes by their
azimuth offset (``metrics.azimuth_error_modes``).

Before the test split is scored, the confidence is calibrated on the validation split
(``mvkp_jax.calibration``) and the fit saved as ``<workdir>/calibration.json``, which
``PoseEstimator`` applies.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging
from scipy import stats

from mvkp_jax import atomic, calibration, plots, report, scoring
from mvkp_jax import workdir as wd
from mvkp_jax.data import sources
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.metrics import (azimuth_error_modes, azimuth_offsets_deg, pose_errors_deg,
                              viewpoint_metrics)
from mvkp_jax.workdir import PREDICTIONS_FILE, load_predictions  # noqa: F401 - experiments/

EVAL_BATCH = 32
COVERAGES = (0.1, 0.25, 0.5, 0.75, 1.0)


def _angles(out: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([out["azimuth"], out["elevation"], out["tilt"]], axis=-1)


def estimator_predict_fn(estimator: PoseEstimator) -> scoring.PredictFn:
    """``scoring.evaluate``'s predict function of a ``PoseEstimator``: angles, calibrated and
    raw confidence."""
    def predict(images: np.ndarray) -> dict[str, np.ndarray]:
        out = estimator.predict(images, batch_size=EVAL_BATCH)
        return {"angles": _angles(out), "confidence": out["confidence"],
                "raw_confidence": out["raw_confidence"]}
    return predict


def fit_calibration(estimator: PoseEstimator, val: dict[str, np.ndarray], workdir: Path
                    ) -> calibration.PlattCalibration | None:
    """Fit the confidence on the val split (images, angles), save it in the workdir and
    install it in ``estimator``; None (and no file) when the split is empty."""
    estimator.calibration = None  # raw scores with the default window
    if len(val["image"]) == 0:
        logging.warning("empty validation split: the confidence stays uncalibrated")
        return None
    predictions, _ = scoring.evaluate(estimator_predict_fn(estimator), val)
    correct = predictions["error_deg"] < calibration.THRESHOLD_DEG
    fit = calibration.fit_platt(predictions["raw_confidence"], correct,
                                half_width_deg=estimator.half_width,
                                checkpoint=estimator.checkpoint,
                                test_time_flip=estimator.test_time_flip)
    fit.save(workdir)
    estimator.calibration = fit
    return fit


def correspondence_overlays(estimator: PoseEstimator, images: np.ndarray, out_dir: Path,
                            category: str, keypoints: np.ndarray | None = None,
                            visible: np.ndarray | None = None) -> list[Path]:
    """Figure-2a style PNGs for the first ``report.NUM_OVERLAYS`` images; ``keypoints``
    (B, N, 2) and ``visible`` (B, N), when given, mark where each keypoint truly is."""
    model = estimator.model
    maps_fn = jax.jit(lambda x: model.correspondence_maps(model.encoder(x),
                                                          estimator.template_desc))
    maps = np.asarray(maps_fn(jnp.asarray(images[:report.NUM_OVERLAYS])))  # (K, h, w, m*N)
    return report.plot_correspondence_overlays(
        images, maps, estimator.templates, out_dir, category, keypoints, visible,
        keypoint_ids=report.overlay_keypoint_ids(estimator.template_desc.shape[1]))


SymmetryOrders = Callable[[np.ndarray], "np.ndarray | None"]


def symmetry_scores(predictions: dict[str, np.ndarray], arrays: dict[str, np.ndarray],
                    symmetry_orders: SymmetryOrders | None) -> dict | None:
    """The split's ``scoring.symmetry_aware_scores`` where its models' symmetries are known
    (``symmetry_orders``: instance ids (B,) -> orders (B,) or None), else None; adds the
    per-image ``symmetry_order`` and ``symmetric_error_deg`` to ``predictions``, in place."""
    if symmetry_orders is None or "instance" not in arrays:
        return None
    orders = symmetry_orders(np.asarray(arrays["instance"]))
    if orders is None:
        return None
    errors, scores = scoring.symmetry_aware_scores(predictions, orders)
    predictions["symmetry_order"], predictions["symmetric_error_deg"] = orders, errors
    return scores


def shifted_split_report(data, predict: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                         test_metrics: dict, out_dir: Path,
                         symmetry_orders: SymmetryOrders | None = None
                         ) -> tuple[dict[str, Any], str]:
    """Score the shifted test splits a synthetic set has (``data.extra``: ``test_ood``,
    held-out styles; ``test_appearance``, held-out appearance) beside the in-family test
    split.

    Args:
      data: ``ExperimentData`` (or anything with ``extra`` names and ``split_arrays``).
      predict: images (B, H, W, 3) -> (predicted angles (B, 3) degrees, confidence (B,)).
      test_metrics: ``viewpoint_metrics`` of the in-family test split (with its
        ``symmetry_aware`` scores where known).
      symmetry_orders: see ``symmetry_scores``.
    Returns:
      per split its metrics plus ``acc_pi_6_ratio`` (its Acc_pi/6 over the test split's;
      likewise inside ``symmetry_aware``), and a markdown table; ({}, "") when the data has
      no shifted split. Writes ``<split>_predictions.npz`` for each into ``out_dir``.
    """
    def predict_fn(images):
        pred, conf = predict(images)
        return {"angles": pred, "confidence": conf}

    scored: dict[str, Any] = {}
    for name in getattr(data, "extra", None) or {}:
        arrays = data.split_arrays(name)
        if not len(arrays["image"]):
            continue
        predictions, m = scoring.evaluate(predict_fn, arrays, intervals=True)
        m["acc_pi_6_ratio"] = _ratio(m["acc_pi_6"], test_metrics["acc_pi_6"])
        sym = symmetry_scores(predictions, arrays, symmetry_orders)
        if sym is not None:
            m["symmetry_aware"] = sym
            if "symmetry_aware" in test_metrics:
                sym["acc_pi_6_ratio"] = _ratio(sym["acc_pi_6"],
                                               test_metrics["symmetry_aware"]["acc_pi_6"])
        atomic.save_npz(out_dir / PREDICTIONS_FILE.format(split=name), predictions)
        scored[name] = m
    return scored, report.shifted_markdown(test_metrics, scored)


def _ratio(value: float, base: float) -> float | None:
    return float(value / base) if base > 0 else None


class _WorkdirSplits:
    """The splits of a trained workdir's data, each loaded only when scored."""

    def __init__(self, config: ml_collections.ConfigDict, workdir: Path):
        self._config, self._workdir, self._loaded = config, workdir, {}
        self.extra = sources.extra_split_names(config, workdir)

    def split_arrays(self, split: str) -> dict[str, np.ndarray]:
        if split not in self._loaded:
            self._loaded[split] = sources.load_split(self._config, self._workdir, split)
        return self._loaded[split]


def evaluate_workdir(workdir: str | Path, *, split: str = "test",
                     data: sources.ExperimentData | None = None,
                     test_time_flip: bool | None = None, out: str | Path | None = None,
                     config: ml_collections.ConfigDict | None = None) -> dict[str, Any]:
    """Score a trained workdir (method or baseline) on ``split``; writes and returns the
    report. The confidence is first calibrated on the val split (``calibration.json``).

    ``data``: the experiment's prepared data (the training run passes it); otherwise only
    the splits scored are read from the workdir's data. ``test_time_flip``: predict from each
    image and its mirror (``mvkp_jax.test_time_flip``); None: the workdir config's.
    ``out``: write the report, predictions and calibration there instead of into the
    workdir (whose model is read where it is); ``config``: the data to score (e.g. another
    set's ``data.root``) instead of the workdir config's.
    """
    workdir = Path(workdir).resolve()
    config = wd.load_config(workdir) if config is None else config
    target = workdir if out is None else Path(out).resolve()
    if data is None and not sources.splits_ready(config, workdir):
        data = sources.prepare_data(config, workdir)  # data deleted or never made: make it
    splits = data if data is not None else _WorkdirSplits(config, workdir)
    arrays = splits.split_arrays(split)
    images, true = arrays["image"], arrays["angles"]
    out_dir = wd.report_dir(target)
    out_dir.mkdir(parents=True, exist_ok=True)
    estimator = PoseEstimator.from_checkpoint(workdir, test_time_flip=test_time_flip)
    fit = fit_calibration(estimator, splits.split_arrays("val"), target)
    predictions, metrics = scoring.evaluate(estimator_predict_fn(estimator), arrays,
                                            intervals=True)

    def symmetry_orders(instances):
        return sources.azimuth_symmetry_orders(config, workdir, instances)

    symmetry_aware = symmetry_scores(predictions, arrays, symmetry_orders)
    wd.save_predictions(target, split, **predictions)
    pred, errors = predictions["predicted"], predictions["error_deg"]
    legacy = viewpoint_metrics(pose_errors_deg(pred, true, legacy_sqrt2=True))
    confidence = confidence_report(predictions["confidence"], predictions["raw_confidence"],
                                   errors, fit)
    flip = ", test-time flip" if estimator.test_time_flip else ""
    name = f"{config.category} ({config.method}, {config.name}{flip})"
    plot_paths = report.plot_split(name, images, predictions, metrics, confidence, out_dir)
    if estimator.method == "method":
        plot_paths += correspondence_overlays(estimator, images, out_dir, config.category,
                                              arrays.get("keypoints"),
                                              arrays.get("keypoint_visible"))
    markdown = report.split_markdown(name, split, config.category, metrics, legacy, confidence)
    result = {
        "category": config.category, "method": config.method, "config": config.name,
        "split": split, "num_views": int(config.model.num_views),
        "test_time_flip": estimator.test_time_flip,
        "use_query_branch": bool(config.model.pose.use_query_branch),
        "regime": config.data.regime, "per_class": {config.category: metrics},
        "legacy_sqrt2": {config.category: legacy},
        "mean_confidence": float(np.mean(predictions["confidence"])),
        "confidence": confidence,
        "plots": [str(p.relative_to(target)) for p in plot_paths],
    }
    if symmetry_aware is not None:
        result["symmetry_aware"] = symmetry_aware
        markdown += report.symmetry_markdown(split, symmetry_aware)
    if split == "test":  # the shifted test splits beside the in-family one (issue 19)
        def predict(batch):
            o = estimator.predict(batch, batch_size=EVAL_BATCH)
            return _angles(o), o["confidence"]

        test_metrics = (metrics if symmetry_aware is None
                        else {**metrics, "symmetry_aware": symmetry_aware})
        shifted, lines = shifted_split_report(splits, predict, test_metrics, out_dir,
                                              symmetry_orders)
        if shifted:
            result["shifted_splits"] = shifted
            markdown += lines
    markdown += _error_modes(target, split, predictions, result)
    return report.write(target, result, markdown)


def _error_modes(workdir: Path, split: str, predictions: dict[str, np.ndarray],
                 result: dict[str, Any]) -> str:
    """Put each scored split's error modes (``metrics.azimuth_error_modes``; the shifted
    splits' from their saved predictions) into ``result["error_modes"]``, draw their azimuth
    offsets (``report/azimuth_offsets.png``) and return the markdown table."""
    shifted = result.get("shifted_splits", {})
    scored = {split: predictions, **{name: load_predictions(workdir, name) for name in shifted}}
    result["error_modes"] = {name: azimuth_error_modes(p["predicted"], p["true"])
                             for name, p in scored.items()}
    path = plots.plot_azimuth_offsets(
        {name: azimuth_offsets_deg(p["predicted"], p["true"]) for name, p in scored.items()},
        wd.report_dir(workdir) / "azimuth_offsets.png")
    result["plots"].append(str(path.relative_to(workdir)))
    return report.error_modes_markdown(result["error_modes"])


def confidence_report(conf: np.ndarray, raw: np.ndarray, errors: np.ndarray,
                      fit: calibration.PlattCalibration | None) -> dict[str, Any]:
    """ECE (calibrated and raw, and what a perfectly calibrated model would score on this many
    images), accuracy vs coverage and rank correlation with the error."""
    correct = errors < calibration.THRESHOLD_DEG
    rho = stats.spearmanr(conf, errors).statistic if np.ptp(conf) > 0 else None
    return {
        "event": "geodesic error < 30 deg", "calibrated": fit is not None,
        "fit": None if fit is None else {"a": fit.a, "b": fit.b, "n": fit.n,
                                         "num_correct": fit.num_correct},
        "ece": calibration.expected_calibration_error(conf, correct),
        "ece_raw": calibration.expected_calibration_error(raw, correct),
        "ece_if_calibrated": calibration.ece_if_calibrated(conf),
        "accuracy_vs_coverage": calibration.accuracy_vs_coverage(conf, correct, COVERAGES),
        "spearman_with_error": None if rho is None else float(rho),
    }
