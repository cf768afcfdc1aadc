"""How well a trained model fits its own training images, beside its held-out ones
(``experiments.evaluate --splits`` predicts, ``experiments.analyze fit`` tabulates).

A model that scores low on the very images it was trained on is short of capacity or steps
(more data will not lift it); one that fits them and fails on held-out images is short of
data or invariance. The same seeded sample size of each split is scored with the workdir's
``PoseEstimator`` (its test-time flip and calibration); nothing is written into the workdir.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mvkp_jax import bootstrap, scoring
from mvkp_jax import workdir as wd
from mvkp_jax.analysis import symmetry
from mvkp_jax.analysis.split_predictions import (SplitLoader, metrics_of,  # noqa: F401
                                                 predict_splits, sample_indices)
from mvkp_jax.data import sources
from mvkp_jax.metrics import ERROR_MODES, azimuth_error_modes
from mvkp_jax.report import MODE_LABELS, error_modes_cells


def score_splits(predict_fn: scoring.PredictFn, load_split: SplitLoader, splits: Sequence[str],
                 *, sample_size: int, seed: int = 0, keep_predictions: bool = False
                 ) -> dict[str, dict[str, Any]]:
    """``summarise`` of each split's sample predicted by ``predict_fn``
    (``split_predictions.predict_splits``). With ``keep_predictions`` each split also holds
    "predictions": the per-image arrays (B,) / (B, 3) and "index", the sampled images'
    indices in the split (B,)."""
    predictions = predict_splits(predict_fn, load_split, splits, sample_size=sample_size,
                                 seed=seed)
    scored = summarise(predictions)
    if keep_predictions:
        for split, p in predictions.items():
            scored[split]["predictions"] = p
    return scored


def summarise(predictions: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    """Each split's saved predictions scored: {split: {"n", "n_objects" (None: not known),
    "metrics" (``scoring.evaluate``'s, with 95% intervals over the objects), "error_modes"
    (``metrics.azimuth_error_modes``), "minus_last" (this split's Acc_pi/6 and MedErr minus
    the last split's, ``bootstrap.independent_difference``; absent on the last)}}."""
    if not predictions:
        raise ValueError("give at least one split")
    scored, errors = {}, {}
    for split, p in predictions.items():
        groups = bootstrap.known_groups(p.get("instance"))
        errors[split] = (p["error_deg"], groups)
        scored[split] = {"n": int(len(p["error_deg"])),
                         "n_objects": None if groups is None else int(np.unique(groups).size),
                         "metrics": metrics_of(p),
                         "error_modes": azimuth_error_modes(p["predicted"], p["true"])}
    splits = list(predictions)
    last = splits[-1]
    for split in splits[:-1]:
        (a, ga), (b, gb) = errors[split], errors[last]
        both = ga is not None and gb is not None
        d = bootstrap.independent_difference(a, b, groups_a=ga if both else None,
                                             groups_b=gb if both else None)
        scored[split]["minus_last"] = {k: d[k] for k in ("acc_pi_6", "med_err")}
    return scored


def fit_gap(workdir: str | Path, splits: Sequence[str], *, sample_size: int, seed: int = 0,
            keep_predictions: bool = False) -> dict[str, dict[str, Any]]:
    """``score_splits`` of a trained workdir's model on its own data's ``splits``."""
    from mvkp_jax.evaluation import estimator_predict_fn
    from mvkp_jax.inference import PoseEstimator

    config = wd.load_config(workdir)
    if not sources.splits_ready(config, workdir):
        raise FileNotFoundError(f"{workdir}: its data set is missing or incomplete "
                                f"({sources.synthetic_root(config, workdir)})")
    estimator = PoseEstimator.from_checkpoint(workdir)
    return score_splits(estimator_predict_fn(estimator),
                        lambda split: sources.load_split(config, workdir, split), splits,
                        sample_size=sample_size, seed=seed,
                        keep_predictions=keep_predictions)


def predictions_path(folder: str | Path, index: int, workdir: str | Path, split: str) -> Path:
    """Where ``fit_gap --predictions_dir`` writes workdir number ``index`` (from 1)'s split."""
    return Path(folder) / f"{index}_{Path(workdir).resolve().name}" / f"{split}.npz"


def format_table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Markdown: per workdir and split the sample's Acc_pi/6 and MedErr (95% intervals over
    the objects), its error modes and its difference to the workdir's last split."""
    lines = ["| workdir | split | n (objects) | Acc_pi/6 | MedErr | Acc_pi/6 minus last split | "
             + " | ".join(MODE_LABELS[m] for m in (*ERROR_MODES, "whole_turn")) + " |",
             "|---|---|---:|---:|---:|---:|" + "---:|" * (len(ERROR_MODES) + 1)]
    for workdir, splits in results.items():
        for split, r in splits.items():
            m, ci = r["metrics"], r["metrics"].get("ci95", {})
            objects = "" if r["n_objects"] is None else f" ({r['n_objects']})"
            acc = _with_interval(m["acc_pi_6"], ci.get("acc_pi_6"), ".3f")
            med = _with_interval(m["med_err"], ci.get("med_err"), ".1f")
            minus = symmetry.difference_cell(r.get("minus_last", {}).get("acc_pi_6"))
            modes = " | ".join(error_modes_cells(r["error_modes"]))
            lines.append(f"| {workdir} | {split} | {r['n']}{objects} | {acc} | {med} | "
                         f"{minus} | {modes} |")
    return "\n".join(lines) + "\n"


def _with_interval(value: float, interval, spec: str) -> str:
    if not interval or interval[0] is None or not np.isfinite(interval[0]):
        return f"{value:{spec}}"
    return f"{value:{spec}} [{interval[0]:{spec}}, {interval[1]:{spec}}]"
