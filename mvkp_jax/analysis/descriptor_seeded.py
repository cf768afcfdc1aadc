"""Two stage-1 settings, each trained with several seeds, compared on every test split their
descriptor reports scored (``experiments.analyze seeds --stage=descriptor``). Flag-free, so
tests import it.

Run s of the variant is paired with run s of the reference (the same seed: the same batches,
initialisation and evaluation pairs), and every run must have scored the same images. Per
split and statistic (PCK at each threshold, keypoint identity): each setting's mean over
seeds and the mean paired difference, with a two-level bootstrap over seeds and the objects
(``bootstrap.seeded_rate_difference``); on each shifted split also the ratio to the
in-family split, and how much it moved (``bootstrap.seeded_rate_ratio_difference``). On a
synthetic set, ``compare_by_style`` gives the same per model style (office, stool, ...).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mvkp_jax.analysis import symmetry
from mvkp_jax import bootstrap
from mvkp_jax.data import sources, synthetic_format
from mvkp_jax.data.synthetic_format import EXTRA_SPLITS
from mvkp_jax.shapes import get_family
from mvkp_jax.workdir import descriptor_report_dir, load_config

BY_STYLE_STATISTICS = ("pck_8", "keypoint_identity")

# statistic -> (hits, counts) in a descriptor report's per-image arrays
STATISTICS = {"pck_4": ("pck_4_hits", "pck_count"), "pck_8": ("pck_8_hits", "pck_count"),
              "pck_16": ("pck_16_hits", "pck_count"),
              "keypoint_identity": ("identity_hits", "identity_count")}


def per_image_path(workdir: str | Path, split: str) -> Path:
    name = "per_image.npz" if split == "test" else f"per_image_{split}.npz"
    return descriptor_report_dir(workdir) / name


def split_arrays(workdirs: Sequence[str], split: str) -> tuple[dict[str, np.ndarray],
                                                                  np.ndarray | None]:
    """({array name: (S, B)}, (B,) object ids or None) of the runs' reports on ``split``.
    Raises ValueError when the runs scored other images (other objects or counts)."""
    loaded = []
    for w in workdirs:
        with np.load(per_image_path(w, split)) as arrays:
            loaded.append({k: arrays[k] for k in arrays.files})
    first = loaded[0]
    for w, arrays in zip(workdirs[1:], loaded[1:]):
        same = arrays["pck_count"].shape == first["pck_count"].shape and (
            "instance" not in first or np.array_equal(arrays.get("instance"),
                                                      first["instance"]))
        if not same:
            raise ValueError(f"{w} scored other images of {split!r} than {workdirs[0]}")
    names = {n for pair in STATISTICS.values() for n in pair}
    stacked = {n: np.stack([a[n] for a in loaded]) for n in names}
    return stacked, first.get("instance")


def shared_splits(workdirs: Sequence[str]) -> list[str]:
    """The test splits every workdir's descriptor report scored, in-family first."""
    return [s for s in ("test", *EXTRA_SPLITS)
            if all(per_image_path(w, s).exists() for w in workdirs)]


def compare(reference: Sequence[str], variant: Sequence[str], *, num_resamples: int = 2000
            ) -> dict[str, dict[str, Any]]:
    """{split: {"n", "n_objects", "difference": {statistic: seeded_rate_difference (a: the
    variant)}, and on shifted splits "ratio": {statistic: seeded_rate_ratio_difference}}}."""
    if len(reference) != len(variant) or not reference:
        raise ValueError(f"give one reference run per variant run (paired by seed); got "
                         f"{len(reference)} and {len(variant)}")
    splits = shared_splits([*reference, *variant])
    if "test" not in splits:
        raise ValueError("every run needs a descriptor report with per_image.npz: run "
                         "`experiments.evaluate --stage=descriptor` on it first")
    k = len(reference)
    loaded = {s: split_arrays([*variant, *reference], s) for s in splits}
    base, base_groups = loaded["test"]
    out = {}
    for split, (arrays, groups) in loaded.items():
        entry: dict[str, Any] = {
            "n": int(arrays["pck_count"].shape[1]),
            "n_objects": None if groups is None else int(np.unique(groups).size),
            "difference": {}}
        if split != "test":
            entry["ratio"] = {}
        for stat, (hits, counts) in STATISTICS.items():
            this = (arrays[hits][:k], arrays[counts][:k], arrays[hits][k:], arrays[counts][k:])
            entry["difference"][stat] = bootstrap.seeded_rate_difference(
                *this, groups=groups, num_resamples=num_resamples)
            if split != "test":
                entry["ratio"][stat] = bootstrap.seeded_rate_ratio_difference(
                    this, (base[hits][:k], base[counts][:k], base[hits][k:], base[counts][k:]),
                    groups_shifted=groups, groups_base=base_groups,
                    num_resamples=num_resamples)
        out[split] = entry
    return out


def format_table(results: dict[str, dict[str, Any]], reference: Sequence[str],
                 variant: Sequence[str]) -> str:
    """Markdown: per split and statistic, both settings' means, the paired difference and,
    on shifted splits, the ratio to in-family of each and its difference."""
    cell = symmetry.difference_cell
    lines = [f"Reference: {', '.join(Path(w).name for w in reference)}; variant: "
             f"{', '.join(Path(w).name for w in variant)} (run s of each paired, "
             f"{len(reference)} seeds). Stage-1 descriptor reports; means over seeds, 95% "
             "two-level bootstrap intervals (seeds, and the objects shown).", "",
             "| split | n (objects) | statistic | reference | variant | variant minus "
             "reference | per seed | ratio to in-family, reference / variant | ratio "
             "difference |", "|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    for split, r in results.items():
        objects = "" if r["n_objects"] is None else f" ({r['n_objects']})"
        for stat, d in r["difference"].items():
            ratio = r.get("ratio", {}).get(stat)
            ratios = "" if ratio is None else f"{ratio['b']:.3f} / {ratio['a']:.3f}"
            lines.append(f"| {split} | {r['n']}{objects} | {stat} | {d['b']:.3f} | "
                         f"{d['a']:.3f} | {cell(d)} | {symmetry.per_seed_cell(d)} | "
                         f"{ratios} | {'' if ratio is None else cell(ratio)} |")
    return "\n".join(lines) + "\n"


def image_styles(workdir: str, split: str, instances: np.ndarray) -> np.ndarray:
    """(B,) the model style of each scored image, from the workdir's synthetic set."""
    config = load_config(workdir)
    data = synthetic_format.load_synthetic(sources.synthetic_root(config, workdir), split)
    params = data.meta["instance_params"]
    family = get_family(config.category)
    return np.array([family.style_of(params[int(i)]) for i in instances])


def compare_by_style(reference: Sequence[str], variant: Sequence[str], *,
                     num_resamples: int = 2000) -> dict[str, dict[str, dict[str, Any]]]:
    """{split: {style: {"n", "n_objects", statistic: ``bootstrap.seeded_rate_difference``
    (a: the variant), statistic + "_ratio": {"reference", "variant"}: each setting's
    ``bootstrap.seeded_rate_ratio`` of the style's images to the whole in-family split}}}
    for ``BY_STYLE_STATISTICS``. {} when a run is on real data or its reports lack object
    ids."""
    runs = [*reference, *variant]
    if any(load_config(w).data.source != "synthetic" for w in runs):
        return {}
    k = len(reference)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    loaded = {s: split_arrays([*variant, *reference], s) for s in shared_splits(runs)}
    base, base_groups = (loaded["test"] if "test" in loaded
                         else split_arrays([*variant, *reference], "test"))
    for split, (arrays, instances) in loaded.items():
        if instances is None or base_groups is None:
            return {}
        styles = image_styles(runs[0], split, instances)
        out[split] = {}
        for style in np.unique(styles):
            m = styles == style
            entry: dict[str, Any] = {"n": int(m.sum()),
                                     "n_objects": int(np.unique(instances[m]).size)}
            for stat in BY_STYLE_STATISTICS:
                hits, counts = (arrays[name][:, m] for name in STATISTICS[stat])
                entry[stat] = bootstrap.seeded_rate_difference(
                    hits[:k], counts[:k], hits[k:], counts[k:], groups=instances[m],
                    num_resamples=num_resamples)
                base_hits, base_counts = (base[name] for name in STATISTICS[stat])
                entry[f"{stat}_ratio"] = {
                    arm: bootstrap.seeded_rate_ratio(
                        hits[rows], counts[rows], base_hits[rows], base_counts[rows],
                        groups_shifted=instances[m], groups_base=base_groups,
                        num_resamples=num_resamples)
                    for arm, rows in (("variant", slice(0, k)), ("reference", slice(k, None)))}
            out[split][str(style)] = entry
    return out


def format_style_table(by_style: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Markdown: ``compare_by_style``, a row per split, style and statistic."""
    cell, ratio_cell = symmetry.difference_cell, symmetry.value_cell
    lines = ["| split | style | n (objects) | statistic | reference | variant | variant minus "
             "reference | per seed | ratio to all in-family, reference | variant |",
             "|---|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    for split, styles in by_style.items():
        for style, r in styles.items():
            for stat in BY_STYLE_STATISTICS:
                d, ratio = r[stat], r[f"{stat}_ratio"]
                lines.append(f"| {split} | {style} | {r['n']} ({r['n_objects']}) | {stat} | "
                             f"{d['b']:.3f} | {d['a']:.3f} | {cell(d)} | "
                             f"{symmetry.per_seed_cell(d)} | "
                             f"{ratio_cell(ratio['reference'])} | {ratio_cell(ratio['variant'])} |")
    return "\n".join(lines) + "\n"
