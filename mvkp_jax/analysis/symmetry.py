"""Re-scoring a trained workdir's saved predictions up to each model's symmetry
(``experiments.analyze symmetry``), per split and per style.

Flag-free, so tests and other tools import it without absl's global flags. Reads only the
report's ``<split>_predictions.npz`` and the synthetic set's annotations and ``meta.json``:
no model is run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any

import numpy as np

from mvkp_jax import bootstrap, scoring
from mvkp_jax.calibration import THRESHOLD_DEG
from mvkp_jax.data import sources, synthetic_format
from mvkp_jax.shapes import get_family, symmetry
from mvkp_jax.workdir import load_config, load_predictions, predictions_path

SPLITS = ("test",) + synthetic_format.EXTRA_SPLITS


@functools.lru_cache(maxsize=16)
def _split(root: str, split: str) -> tuple[synthetic_format.SyntheticDataset, np.ndarray]:
    """A set's split and its images' symmetry orders, read and measured once per process
    (workdirs of one ablation share their data)."""
    data = synthetic_format.load_synthetic(root, split)
    return data, symmetry.instance_symmetry_orders(
        data.category, data.meta["instance_params"], data.annotations["instance"])


@dataclasses.dataclass(frozen=True)
class SplitErrors:
    """One split's per-image errors (B,) in degrees, plain and up to symmetry, and what pairs
    them with another run's: the true angles (B, 3) and each image's model (B,) as its
    parameters' JSON (None: not known); ``instances`` (B,), the bootstrap's groups (None:
    resample images); ``styles`` (B,), each image's model style (None: not known)."""

    plain: np.ndarray
    symmetric: np.ndarray
    true: np.ndarray
    models: np.ndarray | None = None
    instances: np.ndarray | None = None
    styles: np.ndarray | None = None

    def same_images(self, other: "SplitErrors") -> bool:
        """Whether ``other`` scored the same images in the same order (same angles, and the
        same models where both know them: two generator versions can share the angles)."""
        if not scoring.same_images(self.true, other.true):
            return False
        return (self.models is None or other.models is None
                or np.array_equal(self.models, other.models))


def _acc(errors: np.ndarray) -> float:
    return float(np.mean(errors < THRESHOLD_DEG))


def rescore_workdir(workdir: str) -> dict[str, dict[str, Any]]:
    """``rescore_with_errors(workdir)``'s scores alone."""
    return rescore_with_errors(workdir)[0]


def rescore_with_errors(workdir: str
                        ) -> tuple[dict[str, dict[str, Any]], dict[str, SplitErrors]]:
    """The scores, and each split's per-image errors for paired comparisons
    (``paired_differences``).

    The scores: {split: {"n", "plain" (MedErr, Acc_pi/6), "symmetry_aware"
    (``scoring.symmetry_aware_scores``), "by_style" {style: {"n", "symmetric_fraction",
    "acc_pi_6", "acc_pi_6_symmetry_aware"}}}} for every scored split of a synthetic set; the
    shifted splits add "ratio" and "ratio_symmetry_aware", their Acc_pi/6 over the in-family
    split's with 95% intervals (``bootstrap.accuracy_ratio``).

    Raises:
      ValueError: for a workdir on real data, or predictions that do not match the split's
        images (the data was regenerated since they were written).
    """
    config = load_config(workdir)
    if config.data.source != "synthetic":
        raise ValueError(f"{workdir}: data.source {config.data.source!r}; only a synthetic "
                         "set records its models, and so their symmetries")
    root = sources.synthetic_root(config, workdir)
    family = get_family(config.category)
    out, errors_of = {}, {}
    for split in SPLITS:
        if not predictions_path(workdir, split).exists():
            continue
        pred = load_predictions(workdir, split)
        data, orders = _split(str(root), split)
        ann, params = data.annotations, data.meta["instance_params"]
        if not scoring.same_images(ann["angles"], pred["true"]):
            raise ValueError(f"{predictions_path(workdir, split)} does not match the images of "
                             f"split {split!r} in {root}: score the workdir again")
        instances = ann["instance"]
        sym_errors, sym = scoring.symmetry_aware_scores({**pred, "instance": instances}, orders)
        styles = np.array([family.style_of(params[i]) for i in instances])
        errors = pred["error_deg"]
        models = np.array([json.dumps(params[i], sort_keys=True) for i in instances])
        errors_of[split] = SplitErrors(errors, sym_errors, pred["true"], models,
                                       bootstrap.known_groups(instances), styles)
        out[split] = {
            "n": int(errors.size),
            "plain": {"med_err": float(np.median(errors)), "acc_pi_6": _acc(errors)},
            "symmetry_aware": sym,
            "by_style": {
                str(s): {"n": int(m.sum()), "symmetric_fraction": float(np.mean(orders[m] != 1)),
                         "acc_pi_6": _acc(errors[m]),
                         "acc_pi_6_symmetry_aware": _acc(sym_errors[m])}
                for s in np.unique(styles) for m in [styles == s]},
        }
    if not out:
        raise ValueError(f"{workdir}: no scored split (report/<split>_predictions.npz); "
                         "run experiments.evaluate first")
    if "test" in errors_of:  # each shifted split's Acc_pi/6 over the in-family one's
        base = errors_of["test"]
        for split, e in errors_of.items():
            if split != "test" and e.plain.size > 1 and base.plain.size > 1:
                groups = {"groups_a": e.instances, "groups_b": base.instances}
                out[split]["ratio"] = bootstrap.accuracy_ratio(e.plain, base.plain, **groups)
                out[split]["ratio_symmetry_aware"] = bootstrap.accuracy_ratio(
                    e.symmetric, base.symmetric, **groups)
    return out, errors_of


def paired_differences(errors: dict[str, SplitErrors], reference: dict[str, SplitErrors]
                       ) -> dict[str, dict[str, Any]]:
    """A workdir minus a reference workdir (95% bootstrap): per split the Acc_pi/6 difference,
    plain and up to symmetry ("acc_pi_6", "acc_pi_6_symmetry_aware"), and for each shifted
    split the difference of the two models' ratios to their in-family Acc_pi/6 ("ratio",
    "ratio_symmetry_aware": ``bootstrap.ratio_difference``). Paired on a split where both
    scored the same images ("paired": True); otherwise (e.g. two generator versions, whose
    held-out split alone is shared) each run's images are resampled on their own ("paired":
    False, ``bootstrap.independent_difference``). Splits that only one scored are left out.
    """
    paired = {split: errors[split].same_images(reference[split])
              for split in errors if split in reference}
    out = {}
    for split, same in paired.items():
        e, r = errors[split], reference[split]
        grouped = e.instances is not None and r.instances is not None
        if same:
            difference = functools.partial(bootstrap.paired_difference,
                                           groups=e.instances if grouped else None)
        else:
            difference = functools.partial(bootstrap.independent_difference,
                                           groups_a=e.instances if grouped else None,
                                           groups_b=r.instances if grouped else None)
        out[split] = {
            "n": int(e.plain.size), "n_reference": int(r.plain.size), "paired": same,
            "acc_pi_6": difference(e.plain, r.plain)["acc_pi_6"],
            "acc_pi_6_symmetry_aware": difference(e.symmetric, r.symmetric)["acc_pi_6"]}
        if split != "test" and "test" in paired:
            base_e, base_r = errors["test"], reference["test"]
            sets = (e, base_e, r, base_r)
            pairing = {"paired_shifted": same, "paired_base": paired["test"],
                       "groups": (tuple(x.instances for x in sets)
                                  if all(x.instances is not None for x in sets) else None)}
            out[split]["ratio"] = bootstrap.ratio_difference(
                e.plain, base_e.plain, r.plain, base_r.plain, **pairing)
            out[split]["ratio_symmetry_aware"] = bootstrap.ratio_difference(
                e.symmetric, base_e.symmetric, r.symmetric, base_r.symmetric, **pairing)
    return out


def difference_cell(d: dict[str, Any] | None) -> str:
    """A bootstrap difference as "+0.012 [-0.010, +0.034]" ("n/a" for none)."""
    if not d or d["difference"] is None:
        return "n/a"
    return f"{d['difference']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]"


def value_cell(d: dict[str, Any]) -> str:
    """A bootstrap estimate as "0.812 [0.790, 0.834]"."""
    return f"{d['value']:.3f} [{d['low']:.3f}, {d['high']:.3f}]"


def per_seed_cell(d: dict[str, Any]) -> str:
    """A seeded difference's per-seed values as "+0.012, -0.004, ..."."""
    return ", ".join(f"{v:+.3f}" for v in d["per_seed"])


def format_paired_table(reference: str, differences: dict[str, dict[str, dict[str, Any]]]
                        ) -> str:
    """Markdown: each workdir minus ``reference`` (``paired_differences``), per split."""
    lines = [f"Minus {reference} (95% bootstrap over the objects shown, so that an object's "
             "views are drawn together; images 'same': paired on them, 'other': each run's "
             "objects resampled on their own):", "",
             "| workdir | split | n | images | Acc_pi/6 | up to symmetry | ratio to test | "
             "up to symmetry: ratio |", "|---|---|---:|---|---|---|---|---|"]
    for workdir, splits in differences.items():
        for split, d in splits.items():
            images = "same" if d["paired"] else "other"
            lines.append(f"| {workdir} | {split} | {d['n']} | {images} | "
                         f"{difference_cell(d['acc_pi_6'])} "
                         f"| {difference_cell(d['acc_pi_6_symmetry_aware'])} | "
                         f"{difference_cell(d.get('ratio'))} | "
                         f"{difference_cell(d.get('ratio_symmetry_aware'))} |")
    return "\n".join(lines) + "\n"


def _ratio_cell(r: dict[str, Any] | None) -> str:
    if not r or r["ratio"] is None:
        return "n/a"
    return f"{r['ratio']:.3f} [{r['low']:.3f}, {r['high']:.3f}]"


def format_table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Markdown: per workdir and split the plain and up-to-symmetry scores and their ratios to
    the in-family split (95% intervals), then per style."""
    lines = ["| workdir | split | n | symmetric models | Acc_pi/6 | up to symmetry | "
             "ratio to test | up to symmetry: ratio |", "|---|---|---:|---:|---:|---:|---|---|"]
    styles = ["| workdir | split | style | n | symmetric models | Acc_pi/6 | up to symmetry |",
              "|---|---|---|---:|---:|---:|---:|"]
    for workdir, splits in results.items():
        for split, r in splits.items():
            sym = r["symmetry_aware"]
            lines.append(f"| {workdir} | {split} | {r['n']} | {sym['symmetric_fraction']:.3f} | "
                         f"{r['plain']['acc_pi_6']:.3f} | {sym['acc_pi_6']:.3f} |"
                         + (" 1 | 1 |" if split == "test" else
                            f" {_ratio_cell(r.get('ratio'))} | "
                            f"{_ratio_cell(r.get('ratio_symmetry_aware'))} |"))
            for style, s in r["by_style"].items():
                styles.append(f"| {workdir} | {split} | {style} | {s['n']} | "
                              f"{s['symmetric_fraction']:.3f} | {s['acc_pi_6']:.3f} | "
                              f"{s['acc_pi_6_symmetry_aware']:.3f} |")
    return "\n".join(lines) + "\n\nBy style:\n\n" + "\n".join(styles) + "\n"
