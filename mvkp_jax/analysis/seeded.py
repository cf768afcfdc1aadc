"""Two settings, each trained with several seeds, compared on every test split they share
(``experiments.analyze seeds`` with ``--reference`` and ``--variant``), or one setting's
seeds scored together (``analyze seeds --workdirs``).

Run s of the variant is paired with run s of the reference (e.g. the two share run s's stage
1), and every run must have scored the same images of a split. Each split gets the mean over
seeds of each setting's metrics and of the paired difference, with a two-level bootstrap
interval (``bootstrap.seeded_difference``): seeds, and independently the objects shown
(the images where the objects are not known).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mvkp_jax.analysis import symmetry
from mvkp_jax import bootstrap, scoring
from mvkp_jax.calibration import THRESHOLD_DEG
from mvkp_jax.data.synthetic_format import EXTRA_SPLITS
from mvkp_jax.workdir import load_config, load_predictions, predictions_path

TEST_SPLITS = ("test", *EXTRA_SPLITS)


def split_errors(workdirs: Sequence[str], split: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(S, B) errors of the runs on ``split`` and the (B,) object ids to resample (None:
    images; ``scoring.paired_groups``). Raises ValueError when the runs scored different
    images."""
    predictions = {f"{w} ({split})": load_predictions(w, split) for w in workdirs}
    return (np.stack([p["error_deg"] for p in predictions.values()]),
            scoring.paired_groups(predictions))


def shared_splits(workdirs: Sequence[str]) -> list[str]:
    """The test splits every workdir has scored, in ``TEST_SPLITS`` order."""
    return [s for s in TEST_SPLITS if all(predictions_path(w, s).exists() for w in workdirs)]


def compare(reference: Sequence[str], variant: Sequence[str], *, num_resamples: int = 2000
            ) -> dict[str, dict[str, Any]]:
    """{split: {"n", "n_objects" (None: images resampled), "reference", "variant"
    (``bootstrap.seeded_interval``), "difference" (variant minus reference,
    ``bootstrap.seeded_difference``)}} for every split all runs scored."""
    if len(reference) != len(variant) or not reference:
        raise ValueError(f"give one reference run per variant run (paired by seed); got "
                         f"{len(reference)} and {len(variant)}")
    splits = shared_splits([*reference, *variant])
    if not splits:
        raise ValueError("no test split was scored by every run: evaluate them first")
    out = {}
    for split in splits:
        errors, groups = split_errors([*reference, *variant], split)
        ref, var = errors[:len(reference)], errors[len(reference):]
        out[split] = {
            "n": int(errors.shape[1]),
            "n_objects": None if groups is None else int(np.unique(groups).size),
            "reference": bootstrap.seeded_interval(ref, groups=groups,
                                                   num_resamples=num_resamples),
            "variant": bootstrap.seeded_interval(var, groups=groups,
                                                 num_resamples=num_resamples),
            "difference": bootstrap.seeded_difference(var, ref, groups=groups,
                                                      num_resamples=num_resamples)}
    return out


def score(workdirs: Sequence[str], *, num_resamples: int = 2000) -> dict[str, dict[str, Any]]:
    """One setting over seeds: {split: {"n", "n_objects" (None: images resampled),
    "metrics" (``bootstrap.seeded_interval``: MedErr and Acc at pi/6, pi/8, pi/12)}} for every
    split all runs scored. Raises ValueError when the runs scored different images."""
    if not workdirs:
        raise ValueError("give at least one run")
    splits = shared_splits(workdirs)
    if not splits:
        raise ValueError("no test split was scored by every run: evaluate them first")
    out = {}
    for split in splits:
        errors, groups = split_errors(workdirs, split)
        out[split] = {"n": int(errors.shape[1]),
                      "n_objects": None if groups is None else int(np.unique(groups).size),
                      "metrics": bootstrap.seeded_interval(errors, groups=groups,
                                                           num_resamples=num_resamples)}
    return out


def format_score_table(results: dict[str, dict[str, Any]], workdirs: Sequence[str]) -> str:
    """Markdown: ``score``'s metrics per split, with each seed's own values."""
    seeds = f"{len(workdirs)} seed{'s' if len(workdirs) > 1 else ''}"
    lines = [f"Runs: {', '.join(Path(w).name for w in workdirs)} ({seeds}). "
             "Means over seeds, 95% two-level bootstrap intervals (seeds, and the objects "
             "shown: images where not known); per seed: each run's own value.", "",
             "| split | n (objects) | Acc_pi/6 | per seed | Acc_pi/8 | Acc_pi/12 | MedErr | "
             "per seed |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for split, r in results.items():
        m = r["metrics"]
        objects = "" if r["n_objects"] is None else f" ({r['n_objects']})"
        lines.append(f"| {split} | {r['n']}{objects} | {symmetry.value_cell(m['acc_pi_6'])}"
                     f" | {_values(m['acc_pi_6'])} | {symmetry.value_cell(m['acc_pi_8'])} | "
                     f"{symmetry.value_cell(m['acc_pi_12'])} | "
                     f"{m['med_err']['value']:.1f} [{m['med_err']['low']:.1f}, "
                     f"{m['med_err']['high']:.1f}] | {_values(m['med_err'], '.1f')} |")
    return "\n".join(lines) + "\n"


def format_score_style_table(by_style: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Markdown: ``score_by_style``'s Acc_pi/6 and ratios to in-family, a row per split and
    style, plain and up to symmetry."""
    def ratio(r, key):
        return "n/a" if key not in r else (f"{symmetry.value_cell(r[key])} "
                                           f"({_values(r[key])})")

    lines = ["| split | style | n (objects) | Acc_pi/6 | up to symmetry | ratio to all "
             "in-family (per seed) | up to symmetry (per seed) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for head, r in _style_rows(by_style):
        lines.append(f"{head}{symmetry.value_cell(r['acc_pi_6'])} | "
                     f"{symmetry.value_cell(r['acc_pi_6_symmetry_aware'])} | "
                     f"{ratio(r, 'ratio')} | {ratio(r, 'ratio_symmetry_aware')} |")
    return "\n".join(lines) + "\n"


def _style_rows(by_style: dict[str, dict[str, dict[str, Any]]]):
    """(the row's first cells "| split | style | n (objects) | ", its entry) per split and
    style of a by-style result."""
    for split, styles in by_style.items():
        for style, r in styles.items():
            objects = "" if r["n_objects"] is None else f" ({r['n_objects']})"
            yield f"| {split} | {style} | {r['n']}{objects} | ", r


def _values(d: dict[str, Any], spec: str = ".3f") -> str:
    """An estimate's per-seed values as "0.712, 0.698"."""
    return ", ".join(f"{v:{spec}}" for v in d["per_seed"])


def format_table(results: dict[str, dict[str, Any]], reference: Sequence[str],
                 variant: Sequence[str]) -> str:
    """Markdown: per split, both settings' Acc_pi/6 and MedErr and their paired difference."""
    seeds = len(reference)
    lines = [f"Reference: {', '.join(Path(w).name for w in reference)}; variant: "
             f"{', '.join(Path(w).name for w in variant)} (run s of each paired, {seeds} "
             "seeds). Means over seeds, 95% two-level bootstrap intervals (seeds, and the "
             "objects shown: images where not known); per seed: each seed's own difference.",
             "", "| split | n (objects) | Acc_pi/6 reference | Acc_pi/6 variant | "
             "variant minus reference | per seed | MedErr variant minus reference |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for split, r in results.items():
        a, m = r["difference"]["acc_pi_6"], r["difference"]["med_err"]
        objects = "" if r["n_objects"] is None else f" ({r['n_objects']})"
        lines.append(
            f"| {split} | {r['n']}{objects} | {r['reference']['acc_pi_6']['value']:.3f} | "
            f"{r['variant']['acc_pi_6']['value']:.3f} | {symmetry.difference_cell(a)} | "
            f"{symmetry.per_seed_cell(a)} | "
            f"{m['difference']:+.2f} [{m['low']:+.2f}, {m['high']:+.2f}] |")
    return "\n".join(lines) + "\n"


def compare_by_style(reference: Sequence[str], variant: Sequence[str], *,
                     num_resamples: int = 2000) -> dict[str, dict[str, dict[str, Any]]]:
    """Per split and per model style of a synthetic set, the paired variant-minus-reference
    Acc_pi/6 over seeds, plain and up to each model's symmetry (``analysis.symmetry``):
    {split: {style: {"n", "n_objects", "acc_pi_6", "acc_pi_6_symmetry_aware"
    (``bootstrap.seeded_difference``'s "acc_pi_6"), and "ratio", "ratio_symmetry_aware":
    {"reference", "variant"}: each setting's Acc_pi/6 on the style's images over its Acc_pi/6
    on the whole in-family split (``bootstrap.seeded_rate_ratio``)}}}, with the style "all"
    for the whole split. {} when a run is on real data (no styles). Raises ValueError when
    the runs scored other images."""
    k = len(reference)
    arms = {"reference": slice(0, k), "variant": slice(k, None)}

    def cells(e, groups):
        return bootstrap.seeded_difference(e[k:], e[:k], groups=groups,
                                           num_resamples=num_resamples)["acc_pi_6"]

    return _by_style([*reference, *variant], cells, arms, num_resamples)


def score_by_style(workdirs: Sequence[str], *, num_resamples: int = 2000
                   ) -> dict[str, dict[str, dict[str, Any]]]:
    """One setting over seeds, per split and model style of a synthetic set: {split: {style:
    {"n", "n_objects", "acc_pi_6", "acc_pi_6_symmetry_aware" (``bootstrap.seeded_interval``'s
    "acc_pi_6": the mean over seeds, plain and up to each model's symmetry), and "ratio",
    "ratio_symmetry_aware" (the style's Acc_pi/6 over the whole in-family split's,
    ``bootstrap.seeded_rate_ratio``)}}}, with the style "all" for the whole split. {} on real
    data. Raises ValueError when the runs scored other images."""
    def cells(e, groups):
        return bootstrap.seeded_interval(e, groups=groups,
                                         num_resamples=num_resamples)["acc_pi_6"]

    return _by_style(workdirs, cells, None, num_resamples)


def _by_style(runs: Sequence[str], cells, arms: dict[str, slice] | None, num_resamples: int
              ) -> dict[str, dict[str, dict[str, Any]]]:
    """``cells(errors (S, B_style), groups)`` per split and style, plain and up to symmetry,
    and the ratios to in-family of each arm's rows (``arms``: name -> rows; None: one
    setting, all rows, the ratio itself)."""
    if any(load_config(w).data.source != "synthetic" for w in runs):
        return {}
    scored = [symmetry.rescore_with_errors(w)[1] for w in runs]
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for split in [s for s in TEST_SPLITS if all(s in errors for errors in scored)]:
        first = scored[0][split]
        for w, errors in zip(runs[1:], scored[1:]):
            if not first.same_images(errors[split]):
                raise ValueError(f"{w} was scored on other images of {split!r} than {runs[0]}")
        masks = {"all": np.ones(first.plain.size, bool),
                 **{str(s): first.styles == s for s in np.unique(first.styles)}}
        out[split] = {}
        for style, mask in masks.items():
            groups = None if first.instances is None else first.instances[mask]
            entry = {"n": int(mask.sum()),
                     "n_objects": None if groups is None else int(np.unique(groups).size)}
            for key, kind, ratio_key in (("acc_pi_6", "plain", "ratio"),
                                         ("acc_pi_6_symmetry_aware", "symmetric",
                                          "ratio_symmetry_aware")):
                e = np.stack([getattr(errors[split], kind)[mask] for errors in scored])
                entry[key] = cells(e, groups)
                if "test" in scored[0]:
                    def ratio(rows, e=e, kind=kind, groups=groups):
                        return _style_ratio(e[rows], scored[rows], kind, groups,
                                            scored[0]["test"].instances, num_resamples)

                    entry[ratio_key] = (ratio(slice(None)) if arms is None else
                                        {arm: ratio(rows) for arm, rows in arms.items()})
            out[split][style] = entry
    return out


def _style_ratio(errors: np.ndarray, scored: list, kind: str, groups: np.ndarray | None,
                 base_groups: np.ndarray | None, num_resamples: int) -> dict[str, Any]:
    """One setting's Acc_pi/6 on a style's images (errors (S, B), a row per seed; objects
    ``groups``) over its Acc_pi/6 on the whole in-family split (objects ``base_groups``), as a
    rate ratio over seeds."""
    base = np.stack([getattr(e["test"], kind) for e in scored])
    hits, base_hits = (errors < THRESHOLD_DEG), (base < THRESHOLD_DEG)
    return bootstrap.seeded_rate_ratio(hits, np.ones_like(hits), base_hits,
                                       np.ones_like(base_hits), groups_shifted=groups,
                                       groups_base=base_groups,
                                       num_resamples=num_resamples)


def format_style_table(by_style: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Markdown: ``compare_by_style``'s differences, a row per split and style."""
    cell = symmetry.difference_cell

    def ratios(r, key):
        if key not in r:
            return "n/a"
        return " / ".join(symmetry.value_cell(r[key][arm])
                          for arm in ("reference", "variant"))

    lines = ["| split | style | n (objects) | Acc_pi/6 variant minus reference | per seed | "
             "up to symmetry | ratio to all in-family, reference / variant | up to "
             "symmetry |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for head, r in _style_rows(by_style):
        lines.append(f"{head}{cell(r['acc_pi_6'])} | "
                     f"{symmetry.per_seed_cell(r['acc_pi_6'])} | "
                     f"{cell(r['acc_pi_6_symmetry_aware'])} | {ratios(r, 'ratio')} | "
                     f"{ratios(r, 'ratio_symmetry_aware')} |")
    return "\n".join(lines) + "\n"
