"""How well a trained model fits its own training images, beside its held-out ones
(``experiments.fit_gap``). Flag-free, so tests import it.

A model that scores low on the very images it was trained on is short of capacity or steps
(more data will not lift it); one that fits them and fails on held-out images is short of
data or invariance. The same seeded sample size of each split is scored with the workdir's
``PoseEstimator`` (its test-time flip and calibration); nothing is written into the workdir.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from experiments import symmetry_plan
from mvkp_jax import bootstrap, scoring
from mvkp_jax import workdir as wd
from mvkp_jax.data import sources
from mvkp_jax.metrics import ERROR_MODES, azimuth_error_modes
from mvkp_jax.report import MODE_LABELS, error_modes_cells

SplitLoader = Callable[[str], dict[str, np.ndarray]]


def sample_indices(num_images: int, sample_size: int, seed: int) -> np.ndarray:
    """Sorted indices of a seeded uniform sample of ``sample_size`` of ``num_images`` images
    without replacement (all of them when there are no more)."""
    if sample_size < 1:
        raise ValueError(f"sample size must be >= 1; got {sample_size}")
    if num_images <= sample_size:
        return np.arange(num_images)
    rng = np.random.default_rng([seed, num_images])
    return np.sort(rng.choice(num_images, size=sample_size, replace=False))


def score_splits(predict_fn: scoring.PredictFn, load_split: SplitLoader, splits: Sequence[str],
                 *, sample_size: int, seed: int = 0, keep_predictions: bool = False
                 ) -> dict[str, dict[str, Any]]:
    """Each split's sample scored: {split: {"n", "n_objects" (None: not known), "metrics"
    (``scoring.evaluate``'s, with 95% intervals over the objects), "error_modes"
    (``metrics.azimuth_error_modes``), "minus_last" (this split's Acc_pi/6 and MedErr minus
    the last split's, ``bootstrap.independent_difference``; absent on the last)}}. With
    ``keep_predictions`` each split also holds "predictions": ``scoring.evaluate``'s per-image
    arrays (B,) / (B, 3) and "index", the sampled images' indices in the split (B,)."""
    if not splits:
        raise ValueError("give at least one split")
    scored, errors = {}, {}
    for split in splits:
        arrays = load_split(split)
        if not len(arrays["image"]):
            raise ValueError(f"split {split!r} has no images")
        idx = sample_indices(len(arrays["image"]), sample_size, seed)
        predictions, metrics = scoring.evaluate(
            predict_fn, {k: np.asarray(v)[idx] for k, v in arrays.items()
                         if k in ("image", "angles", "instance")}, intervals=True)
        groups = bootstrap.known_groups(predictions.get("instance"))
        errors[split] = (predictions["error_deg"], groups)
        scored[split] = {"n": int(idx.size),
                         "n_objects": None if groups is None else int(np.unique(groups).size),
                         "metrics": metrics,
                         "error_modes": azimuth_error_modes(predictions["predicted"],
                                                            predictions["true"])}
        if keep_predictions:
            scored[split]["predictions"] = {**predictions, "index": idx}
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
            minus = symmetry_plan.difference_cell(r.get("minus_last", {}).get("acc_pi_6"))
            modes = " | ".join(error_modes_cells(r["error_modes"]))
            lines.append(f"| {workdir} | {split} | {r['n']}{objects} | {acc} | {med} | "
                         f"{minus} | {modes} |")
    return "\n".join(lines) + "\n"


def _with_interval(value: float, interval, spec: str) -> str:
    if not interval or interval[0] is None or not np.isfinite(interval[0]):
        return f"{value:{spec}}"
    return f"{value:{spec}} [{interval[0]:{spec}}, {interval[1]:{spec}}]"
