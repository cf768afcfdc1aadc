"""Evaluation of a trained workdir: metrics, report.json / report.md and plots.

Writes ``<workdir>/report/``: ``report.json`` (MedErr, Acc at pi/6, pi/8, pi/12, the
Acc-theta curve, per class, plus the legacy sqrt(2) scores for comparison with old papers,
and the confidence's calibration: ECE and accuracy vs coverage), ``report.md``,
``test_predictions.npz`` (per image: predicted and true angles, geodesic error, calibrated and
raw confidence; paired comparisons between runs read it) and PNGs: the Acc-theta curve to 180
degrees, the best and worst test predictions, the reliability diagram with accuracy vs
coverage, and (for the method) correspondence maps drawn over test images as in the paper's
Figure 2a, with the true keypoint marked. MedErr and Acc_pi/6 come with 95% bootstrap
intervals.

Before the test split is scored, the confidence is calibrated on the validation split
(``mvkp_jax.calibration``) and the fit saved as ``<workdir>/calibration.json``, which
``PoseEstimator`` applies.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging
from scipy import stats

from mvkp_jax import calibration, plots
from mvkp_jax.bootstrap import metric_intervals
from mvkp_jax.inference import PoseEstimator, load_template_views
from mvkp_jax.keypoints import get_schema
from mvkp_jax.metrics import format_metrics_table, pose_errors_deg, viewpoint_metrics
from mvkp_jax.train.experiment_state import load_config

PREDICTIONS_FILE = "{split}_predictions.npz"
NUM_BEST_WORST = 6
NUM_OVERLAYS = 2
OVERLAY_KEYPOINTS = 3
EVAL_BATCH = 32
COVERAGES = (0.1, 0.25, 0.5, 0.75, 1.0)


def _angles(out: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([out["azimuth"], out["elevation"], out["tilt"]], axis=-1)


def fit_calibration(estimator: PoseEstimator, val: dict[str, np.ndarray], workdir: Path
                    ) -> calibration.PlattCalibration | None:
    """Fit the confidence on the val split (images, angles), save it in the workdir and
    install it in ``estimator``; None (and no file) when the split is empty."""
    estimator.calibration = None  # raw scores with the default window
    if len(val["image"]) == 0:
        logging.warning("empty validation split: the confidence stays uncalibrated")
        return None
    out = estimator.predict(val["image"], batch_size=EVAL_BATCH)
    correct = pose_errors_deg(_angles(out), val["angles"]) < calibration.THRESHOLD_DEG
    fit = calibration.fit_platt(out["raw_confidence"], correct,
                                half_width_deg=estimator.half_width,
                                checkpoint=estimator.checkpoint)
    fit.save(workdir)
    estimator.calibration = fit
    return fit


def correspondence_overlays(estimator: PoseEstimator, images: np.ndarray, out_dir: Path,
                            category: str, keypoints: np.ndarray | None = None,
                            visible: np.ndarray | None = None) -> list[Path]:
    """Figure-2a style PNGs for the first ``NUM_OVERLAYS`` images; ``keypoints`` (B, N, 2)
    and ``visible`` (B, N), when given, mark where each keypoint truly is in the query."""
    templates = load_template_views(Path(estimator.workdir))
    model = estimator.model
    m, n = estimator.template_desc.shape[:2]
    schema = get_schema(category)
    keypoint_ids = list(range(0, n, max(1, n // OVERLAY_KEYPOINTS)))[:OVERLAY_KEYPOINTS]
    maps_fn = jax.jit(lambda x: model.correspondence_maps(model.encoder(x),
                                                          estimator.template_desc))
    all_maps = np.asarray(maps_fn(jnp.asarray(images[:NUM_OVERLAYS])))  # (K, h, w, m*N)
    paths = []
    for i, image in enumerate(images[:NUM_OVERLAYS]):
        maps = all_maps[i].reshape(*all_maps.shape[1:3], m, n).transpose(2, 3, 0, 1)
        true_points = None
        if keypoints is not None:
            vis = np.ones(n, bool) if visible is None else np.asarray(visible[i], bool)
            true_points = [keypoints[i][kp] if vis[kp] else None for kp in keypoint_ids]
        paths.append(plots.plot_correspondence(
            image, maps[:, keypoint_ids], list(templates["image"]),
            list(templates["keypoints"]), keypoint_ids, out_dir / f"correspondence_{i}.png",
            keypoint_names=schema.names, true_points=true_points))
    return paths


def _interval_line(metrics: dict) -> str:
    if "ci95" not in metrics:
        return ""
    (m_lo, m_hi), (a_lo, a_hi) = metrics["ci95"]["med_err"], metrics["ci95"]["acc_pi_6"]
    return (f"\n\n95% bootstrap intervals over the {metrics['n']} images: MedErr "
            f"[{m_lo:.2f}, {m_hi:.2f}], Acc_pi/6 [{a_lo:.3f}, {a_hi:.3f}].")


def load_predictions(workdir: str | Path, split: str = "test") -> dict[str, np.ndarray]:
    """Per-image arrays written by ``evaluate_workdir``: predicted / true (B, 3) degrees,
    error_deg (B,), confidence (B,) (calibrated; see ``calibration``) and, in reports written
    since calibration exists, raw_confidence (B,)."""
    path = Path(workdir) / "report" / PREDICTIONS_FILE.format(split=split)
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run python -m experiments.evaluate "
                                f"--workdir={workdir} first")
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def shifted_split_report(data, predict, test_metrics: dict, out_dir: Path
                         ) -> tuple[dict[str, Any], str]:
    """Score the shifted test splits a synthetic set has (``ExperimentData.extra``:
    ``test_ood``, held-out styles; ``test_appearance``, held-out appearance) beside the
    in-family test split.

    Args:
      predict: images (B, H, W, 3) -> (predicted angles (B, 3) degrees, confidence (B,)).
      test_metrics: ``viewpoint_metrics`` of the in-family test split.
    Returns:
      per split its metrics plus ``acc_pi_6_ratio`` (its Acc_pi/6 over the test split's),
      and a markdown table; ({}, "") when the data has no shifted split. Writes
      ``<split>_predictions.npz`` for each.
    """
    extra = getattr(data, "extra", None) or {}
    scored: dict[str, Any] = {}
    for name in extra:
        arrays = data.split_arrays(name)
        if not len(arrays["image"]):
            continue
        pred, conf = predict(arrays["image"])
        errors = pose_errors_deg(pred, arrays["angles"])
        m = viewpoint_metrics(errors)
        if errors.size > 1:
            m["ci95"] = {key: list(v) for key, v in metric_intervals(errors).items()}
        base = test_metrics["acc_pi_6"]
        m["acc_pi_6_ratio"] = float(m["acc_pi_6"] / base) if base > 0 else None
        np.savez(out_dir / PREDICTIONS_FILE.format(split=name), predicted=pred,
                 true=arrays["angles"], error_deg=errors, confidence=conf)
        scored[name] = m
    if not scored:
        return {}, ""
    rows = ["| split | n | MedErr (deg) | Acc_pi/6 | Acc_pi/6 / in-family |",
            "|---|---|---|---|---|",
            f"| test (in-family) | {test_metrics['n']} | {test_metrics['med_err']:.2f} | "
            f"{test_metrics['acc_pi_6']:.3f} | 1 |"]
    for name, m in scored.items():
        ratio = "n/a" if m["acc_pi_6_ratio"] is None else f"{m['acc_pi_6_ratio']:.3f}"
        rows.append(f"| {name} | {m['n']} | {m['med_err']:.2f} | {m['acc_pi_6']:.3f} | {ratio} |")
    return scored, ("\nShifted test splits (test_ood: held-out styles; test_appearance: "
                    "held-out textures, lights and photographs):\n\n" + "\n".join(rows) + "\n")


def evaluate_workdir(workdir: str | Path, *, split: str = "test", data=None) -> dict[str, Any]:
    """Score a trained workdir (method or baseline) on ``split``; writes and returns the
    report. The confidence is first calibrated on the val split (``calibration.json``)."""
    from mvkp_jax.data.sources import prepare_data

    workdir = Path(workdir).resolve()
    config = load_config(workdir)
    if data is None:
        data = prepare_data(config, workdir)
    arrays = data.split_arrays(split)
    images, true = arrays["image"], arrays["angles"]
    out_dir = workdir / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    estimator = PoseEstimator.from_checkpoint(workdir)
    fit = fit_calibration(estimator, data.split_arrays("val"), workdir)
    out = estimator.predict(images, batch_size=EVAL_BATCH)
    pred, conf, raw = _angles(out), out["confidence"], out["raw_confidence"]
    errors = pose_errors_deg(pred, true)
    metrics = viewpoint_metrics(errors)
    if errors.size > 1:
        metrics["ci95"] = {key: list(v) for key, v in metric_intervals(errors).items()}
    np.savez(out_dir / PREDICTIONS_FILE.format(split=split), predicted=pred, true=true,
             error_deg=errors, confidence=conf, raw_confidence=raw)
    legacy = viewpoint_metrics(pose_errors_deg(pred, true, legacy_sqrt2=True))
    confidence = confidence_report(conf, raw, errors, fit)
    name = f"{config.category} ({config.method}, {config.name})"
    plot_paths = [
        plots.plot_acc_curves({name: metrics["acc_curve"]}, out_dir / "acc_theta.png"),
        plots.plot_best_and_worst(images, pred, true, errors, out_dir / "predictions.png",
                                  k=NUM_BEST_WORST),
        plots.plot_reliability(
            calibration.reliability_table(conf, errors < calibration.THRESHOLD_DEG),
            calibration.accuracy_vs_coverage(conf, errors < calibration.THRESHOLD_DEG,
                                             np.linspace(0.05, 1.0, 20)),
            out_dir / "reliability.png", ece=confidence["ece"],
            calibrated=confidence["calibrated"]),
    ]
    if estimator.method == "method":
        plot_paths += correspondence_overlays(estimator, images, out_dir, config.category,
                                              arrays.get("keypoints"),
                                              arrays.get("keypoint_visible"))
    markdown = (f"## {name}, split `{split}`\n\n"
                + format_metrics_table({config.category: metrics})
                + _interval_line(metrics)
                + "\n\n" + _confidence_line(confidence, metrics["acc_pi_6"], split)
                + "\n\nLegacy scores (2-norm / sqrt 2, WRONG, only to compare with older "
                  "papers):\n\n" + format_metrics_table({config.category: legacy}) + "\n")
    report = {
        "category": config.category, "method": config.method, "config": config.name,
        "split": split, "num_views": int(config.model.num_views),
        "use_query_branch": bool(config.model.pose.use_query_branch),
        "regime": config.data.regime, "per_class": {config.category: metrics},
        "legacy_sqrt2": {config.category: legacy},
        "mean_confidence": float(np.mean(conf)),
        "confidence": confidence,
        "plots": [str(p.relative_to(workdir)) for p in plot_paths],
    }
    if split == "test":  # the shifted test splits beside the in-family one (issue 19)
        def predict(batch):
            o = estimator.predict(batch, batch_size=EVAL_BATCH)
            return _angles(o), o["confidence"]

        shifted, lines = shifted_split_report(data, predict, metrics, out_dir)
        if shifted:
            report["shifted_splits"] = shifted
            markdown += lines
    (out_dir / "report.json").write_text(json.dumps(report, indent=2))
    (out_dir / "report.md").write_text(markdown)
    report["markdown"] = markdown
    return report


def confidence_report(conf: np.ndarray, raw: np.ndarray, errors: np.ndarray,
                      fit: calibration.PlattCalibration | None) -> dict[str, Any]:
    """ECE (calibrated and raw), accuracy vs coverage and rank correlation with the error."""
    correct = errors < calibration.THRESHOLD_DEG
    rho = stats.spearmanr(conf, errors).statistic if np.ptp(conf) > 0 else None
    return {
        "event": "geodesic error < 30 deg", "calibrated": fit is not None,
        "fit": None if fit is None else {"a": fit.a, "b": fit.b, "n": fit.n,
                                         "num_correct": fit.num_correct},
        "ece": calibration.expected_calibration_error(conf, correct),
        "ece_raw": calibration.expected_calibration_error(raw, correct),
        "accuracy_vs_coverage": calibration.accuracy_vs_coverage(conf, correct, COVERAGES),
        "spearman_with_error": None if rho is None else float(rho),
    }


def _confidence_line(c: dict[str, Any], acc_all: float, split: str) -> str:
    cov = dict(zip(c["accuracy_vs_coverage"]["coverage"], c["accuracy_vs_coverage"]["accuracy"]))
    what = (f"P(error < pi/6) calibrated on val (n={c['fit']['n']})" if c["calibrated"]
            else "the raw score (no calibration: empty val split)")
    rho = "n/a" if c["spearman_with_error"] is None else f"{c['spearman_with_error']:.2f}"
    note = " (in-sample: calibrated on this split)" if split == "val" and c["calibrated"] else ""
    return (f"Confidence = {what}: ECE {c['ece']:.3f}{note} (raw score {c['ece_raw']:.3f}); "
            f"Acc_pi/6 of the most confident 50% {cov[0.5]:.3f}, 25% {cov[0.25]:.3f} "
            f"(all: {acc_all:.3f}); Spearman with the error {rho}.")
