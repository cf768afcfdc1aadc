"""Scoring a trained workdir with and without the test-time flip (``experiments.evaluate
--test_time_flip=both``, then ``experiments.analyze paired``).

Flag-free, so tests and other tools import it without absl's global flags.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mvkp_jax import bootstrap, scoring
from mvkp_jax.calibration import THRESHOLD_DEG, accuracy_vs_coverage
from mvkp_jax.data import sources
from mvkp_jax.evaluation import estimator_predict_fn
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.workdir import load_config

SELECTIVE_FRACTION = 0.5


def selective_gain(errors_deg: np.ndarray, score: np.ndarray,
                   fraction: float = SELECTIVE_FRACTION) -> float:
    """Acc_pi/6 of the ``fraction`` of images with the highest ``score`` minus Acc_pi/6 of
    all (the report's accuracy vs coverage): errors_deg, score (N,)."""
    correct = np.asarray(errors_deg) < THRESHOLD_DEG
    top = accuracy_vs_coverage(score, correct, (fraction,))["accuracy"][0]
    return float(top - correct.mean())


def score_split(estimator: PoseEstimator, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-image geodesic errors (N,), raw confidences (N,) and, where the split records
    them, instance ids (N,) of one split."""
    predictions, _ = scoring.evaluate(estimator_predict_fn(estimator), arrays)
    return _scored(predictions)


def _scored(predictions: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {"errors": predictions["error_deg"], "raw": predictions["raw_confidence"]}
    if "instance" in predictions:
        out["instance"] = predictions["instance"]
    return out


def compare_workdir(workdir: str) -> dict[str, dict[str, Any]]:
    """{split: {"n", "plain", "flip" (MedErr, Acc_pi/6, selective gain), "difference"}}."""
    config = load_config(workdir)
    splits = ["test", *sources.extra_split_names(config, workdir)]
    arrays = {s: sources.load_split(config, workdir, s) for s in splits}
    scored = {}
    for flip in (False, True):
        est = PoseEstimator.from_checkpoint(workdir, test_time_flip=flip)
        scored[flip] = {s: score_split(est, a) for s, a in arrays.items() if len(a["image"])}
    return paired_rows(scored[False], scored[True])


def compare_predictions(reference: dict[str, dict[str, np.ndarray]],
                        variant: dict[str, dict[str, np.ndarray]], *,
                        names: tuple[str, str] = ("reference", "variant")
                        ) -> dict[str, dict[str, Any]]:
    """``paired_rows`` of two sets of saved per-image predictions ({split: arrays with
    error_deg, raw_confidence, instance where known}) of the same images, over the splits
    both have. Raises ValueError when a split holds other images in the two."""
    rows = {}
    for split in [s for s in reference if s in variant]:
        a, b = reference[split], variant[split]
        if not scoring.same_images(a["true"], b["true"]):
            raise ValueError(f"split {split!r}: the two were scored on other images")
        rows.update(paired_rows({split: _scored(a)}, {split: _scored(b)}, names=names))
    return rows


def paired_rows(plain: dict[str, dict[str, np.ndarray]], flipped: dict[str, dict[str, np.ndarray]],
                *, names: tuple[str, str] = ("plain", "flip")) -> dict[str, dict[str, Any]]:
    """{split: {"n", "n_instances", names[0], names[1] (MedErr, Acc_pi/6, selective gain),
    "difference" (names[1] minus names[0], paired bootstrap over the objects where known)}}
    of two scorings ({split: ``score_split``}) of the same images."""
    rows = {}
    for split, ref in plain.items():
        var = flipped[split]
        # Views of one object are not independent draws: resample objects where known.
        instances = bootstrap.known_groups(ref.get("instance"))
        diff = bootstrap.paired_difference(var["errors"], ref["errors"], groups=instances)
        rows[split] = {
            "n": int(ref["errors"].size),
            "n_instances": None if instances is None else int(np.unique(instances).size),
            **{name: {"med_err": float(np.median(s["errors"])),
                      "acc_pi_6": float(np.mean(s["errors"] < THRESHOLD_DEG)),
                      "selective_gain": selective_gain(s["errors"], s["raw"])}
               for name, s in zip(names, (ref, var))},
            "difference": {k: diff[k] for k in ("med_err", "acc_pi_6")},
        }
    return rows


def format_table(results: dict[str, dict[str, dict[str, Any]]], *,
                 names: tuple[str, str] = ("plain", "flip")) -> str:
    """Markdown rows of ``{workdir: compare_workdir(workdir)}`` (or of ``paired_rows`` with
    ``names``); n: images (objects), the interval resampling the objects where the split
    records them."""
    a, b = names
    lines = [f"| workdir | split | n (objects) | MedErr {a} -> {b} | Acc_pi/6 {a} -> {b} | "
             f"Acc_pi/6 {b} minus {a} [95%] | selective gain {a} -> {b} |",
             "|---|---|---:|---|---|---|---|"]
    for workdir, rows in results.items():
        for split, r in rows.items():
            d = r["difference"]["acc_pi_6"]
            objects = "" if r.get("n_instances") is None else f" ({r['n_instances']})"
            lines.append(
                f"| {Path(workdir).name} | {split} | {r['n']}{objects} | "
                f"{r[a]['med_err']:.1f} -> "
                f"{r[b]['med_err']:.1f} | {r[a]['acc_pi_6']:.3f} -> "
                f"{r[b]['acc_pi_6']:.3f} | {d['difference']:+.3f} [{d['low']:+.3f}, "
                f"{d['high']:+.3f}] | {r[a]['selective_gain']:+.3f} -> "
                f"{r[b]['selective_gain']:+.3f} |")
    return "\n".join(lines) + "\n"
