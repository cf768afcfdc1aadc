"""Evaluation of a trained workdir: metrics, report.json / report.md and plots.

Writes ``<workdir>/report/``: ``report.json`` (MedErr, Acc at pi/6, pi/8, pi/12, the
Acc-theta curve, per class, plus the legacy sqrt(2) scores for comparison with old papers),
``report.md``, ``test_predictions.npz`` (per image: predicted and true angles, geodesic error,
confidence; paired comparisons between runs read it) and PNGs: the Acc-theta curve, a grid of
test images with predicted and true viewpoints, and (for the method) correspondence maps drawn
over test images as in the paper's Figure 2a. MedErr and Acc_pi/6 come with 95% bootstrap
intervals.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mvkp_jax import plots
from mvkp_jax.bootstrap import metric_intervals
from mvkp_jax.keypoints import get_schema
from mvkp_jax.metrics import format_metrics_table, pose_errors_deg, viewpoint_metrics
from mvkp_jax.models.pose_model import ViewpointBaseline, pose_bins
from mvkp_jax.train import pose as stage2
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.experiment_state import abstract_train_state, load_config

PREDICTIONS_FILE = "{split}_predictions.npz"
NUM_GRID = 18
NUM_OVERLAYS = 2
OVERLAY_KEYPOINTS = 3


def _method_predictions(workdir: Path, images: np.ndarray):
    from mvkp_jax.inference import PoseEstimator

    estimator = PoseEstimator.from_checkpoint(workdir)
    pred, conf = stage2.predict_angles(estimator.logits_fn, images, estimator.bins,
                                       batch_size=32, method=estimator.decode)
    return pred, conf, estimator


def _baseline_predictions(workdir: Path, config, images: np.ndarray):
    model = ViewpointBaseline(config, rngs=nnx.Rngs(0))
    checkpointer = Checkpointer(workdir, "baseline")
    target = abstract_train_state(config, model, "baseline")
    state, _ = checkpointer.restore(target, best=checkpointer.best_directory.exists())
    graphdef, _, _ = nnx.split(model, nnx.Param, ...)
    logits = jax.jit(lambda x: nnx.merge(graphdef, state.params, state.rest)(x))
    pred, conf = stage2.predict_angles(logits, images, pose_bins(config), batch_size=32,
                                       method=str(config.pose.decode))
    return pred, conf


def correspondence_overlays(estimator, images: np.ndarray, out_dir: Path,
                            category: str) -> list[Path]:
    """Figure-2a style PNGs for the first ``NUM_OVERLAYS`` images."""
    from mvkp_jax.inference import load_template_views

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
        paths.append(plots.plot_correspondence(
            image, maps[:, keypoint_ids], list(templates["image"]),
            list(templates["keypoints"]), keypoint_ids, out_dir / f"correspondence_{i}.png",
            keypoint_names=schema.names))
    return paths


def _interval_line(metrics: dict) -> str:
    if "ci95" not in metrics:
        return ""
    (m_lo, m_hi), (a_lo, a_hi) = metrics["ci95"]["med_err"], metrics["ci95"]["acc_pi_6"]
    return (f"\n\n95% bootstrap intervals over the {metrics['n']} images: MedErr "
            f"[{m_lo:.2f}, {m_hi:.2f}], Acc_pi/6 [{a_lo:.3f}, {a_hi:.3f}].")


def load_predictions(workdir: str | Path, split: str = "test") -> dict[str, np.ndarray]:
    """Per-image arrays written by ``evaluate_workdir``: predicted / true (B, 3) degrees,
    error_deg (B,), confidence (B,)."""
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
    """Score a trained workdir on ``split``; writes and returns the report."""
    from mvkp_jax.data.sources import prepare_data

    workdir = Path(workdir).resolve()
    config = load_config(workdir)
    if data is None:
        data = prepare_data(config, workdir)
    arrays = data.split_arrays(split)
    images, true = arrays["image"], arrays["angles"]
    out_dir = workdir / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    estimator = None
    if config.method == "baseline":
        pred, conf = _baseline_predictions(workdir, config, images)
    else:
        pred, conf, estimator = _method_predictions(workdir, images)
    errors = pose_errors_deg(pred, true)
    metrics = viewpoint_metrics(errors)
    if errors.size > 1:
        metrics["ci95"] = {key: list(v) for key, v in metric_intervals(errors).items()}
    np.savez(out_dir / PREDICTIONS_FILE.format(split=split), predicted=pred, true=true,
             error_deg=errors, confidence=conf)
    legacy = viewpoint_metrics(pose_errors_deg(pred, true, legacy_sqrt2=True))
    name = f"{config.category} ({config.method}, {config.name})"
    plot_paths = [
        plots.plot_acc_curves({name: metrics["acc_curve"]}, out_dir / "acc_theta.png"),
        plots.plot_predictions(images[:NUM_GRID], pred[:NUM_GRID], true[:NUM_GRID],
                               errors[:NUM_GRID], out_dir / "predictions.png"),
    ]
    if estimator is not None:
        plot_paths += correspondence_overlays(estimator, images, out_dir, config.category)
    markdown = (f"## {name}, split `{split}`\n\n"
                + format_metrics_table({config.category: metrics})
                + _interval_line(metrics)
                + "\n\nLegacy scores (2-norm / sqrt 2, WRONG, only to compare with older "
                  "papers):\n\n" + format_metrics_table({config.category: legacy}) + "\n")
    report = {
        "category": config.category, "method": config.method, "config": config.name,
        "split": split, "num_views": int(config.model.num_views),
        "use_query_branch": bool(config.model.pose.use_query_branch),
        "regime": config.data.regime, "per_class": {config.category: metrics},
        "legacy_sqrt2": {config.category: legacy},
        "mean_confidence": float(np.mean(conf)),
        "plots": [str(p.relative_to(workdir)) for p in plot_paths],
    }
    if split == "test":  # the shifted test splits beside the in-family one (issue 19)
        def predict(batch):
            if config.method == "baseline":
                return _baseline_predictions(workdir, config, batch)
            return _method_predictions(workdir, batch)[:2]

        shifted, lines = shifted_split_report(data, predict, metrics, out_dir)
        if shifted:
            report["shifted_splits"] = shifted
            markdown += lines
    (out_dir / "report.json").write_text(json.dumps(report, indent=2))
    (out_dir / "report.md").write_text(markdown)
    report["markdown"] = markdown
    return report
