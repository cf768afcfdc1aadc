"""The evaluation report of a workdir as people read it: report.md, report.json and PNGs.

Everything here formats or draws numbers ``evaluation`` computed; nothing predicts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mvkp_jax import calibration, plots
from mvkp_jax import workdir as wd
from mvkp_jax.keypoints import get_schema
from mvkp_jax.metrics import ERROR_MODES, format_metrics_table

NUM_BEST_WORST = 6
NUM_OVERLAYS = 2
OVERLAY_KEYPOINTS = 3


def interval_line(metrics: Mapping[str, Any]) -> str:
    if "ci95" not in metrics:
        return ""
    (m_lo, m_hi), (a_lo, a_hi) = metrics["ci95"]["med_err"], metrics["ci95"]["acc_pi_6"]
    over = (f"the {metrics['n_instances']} objects of the {metrics['n']} images"
            if metrics.get("ci95_resampled") == "instances" else f"the {metrics['n']} images")
    return (f"\n\n95% bootstrap intervals over {over}: MedErr "
            f"[{m_lo:.2f}, {m_hi:.2f}], Acc_pi/6 [{a_lo:.3f}, {a_hi:.3f}].")


def confidence_line(c: Mapping[str, Any], acc_all: float, split: str) -> str:
    cov = dict(zip(c["accuracy_vs_coverage"]["coverage"], c["accuracy_vs_coverage"]["accuracy"]))
    what = (f"P(error < pi/6) calibrated on val (n={c['fit']['n']})" if c["calibrated"]
            else "the raw score (no calibration: empty val split)")
    rho = "n/a" if c["spearman_with_error"] is None else f"{c['spearman_with_error']:.2f}"
    note = " (in-sample: calibrated on this split)" if split == "val" and c["calibrated"] else ""
    floor = c.get("ece_if_calibrated")
    floor = ("" if floor is None else
             f", where a perfectly calibrated model would score {floor['median']:.3f} (90%: "
             f"{floor['q90']:.3f}) on these {floor['n']} images")
    return (f"Confidence = {what}: ECE {c['ece']:.3f}{note} (raw score {c['ece_raw']:.3f})"
            f"{floor}; "
            f"Acc_pi/6 of the most confident 50% {cov[0.5]:.3f}, 25% {cov[0.25]:.3f} "
            f"(all: {acc_all:.3f}); Spearman with the error {rho}.")


def split_markdown(name: str, split: str, category: str, metrics: Mapping[str, Any],
                   legacy: Mapping[str, Any], confidence: Mapping[str, Any]) -> str:
    """The markdown of one scored split: metrics, intervals, confidence, legacy scores."""
    return (f"## {name}, split `{split}`\n\n"
            + format_metrics_table({category: metrics})
            + interval_line(metrics)
            + "\n\n" + confidence_line(confidence, metrics["acc_pi_6"], split)
            + "\n\nLegacy scores (2-norm / sqrt 2, WRONG, only to compare with older "
              "papers):\n\n" + format_metrics_table({category: legacy}) + "\n")


def symmetry_markdown(split: str, sym: Mapping[str, Any]) -> str:
    """The line of a split's scores up to its models' symmetry about the up axis."""
    ci = sym.get("ci95", {}).get("acc_pi_6")
    band = f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else ""
    return (f"\nUp to each model's symmetry about its up axis ({sym['symmetric_fraction']:.1%} "
            f"of `{split}` images show a model with one; images per order, 0 continuous, 1 "
            f"none: {sym['by_order']}): MedErr {sym['med_err']:.2f}, Acc_pi/6 "
            f"{sym['acc_pi_6']:.3f}{band}, Acc_pi/8 {sym['acc_pi_8']:.3f}, Acc_pi/12 "
            f"{sym['acc_pi_12']:.3f}.\n")


def shifted_markdown(test_metrics: Mapping[str, Any], scored: Mapping[str, Any]) -> str:
    """The table of the shifted test splits beside the in-family one ("" when none); with
    the scores up to symmetry where every split has them."""
    if not scored:
        return ""
    sym = "symmetry_aware" in test_metrics and all("symmetry_aware" in m
                                                   for m in scored.values())

    def ratio(value):
        return "n/a" if value is None else f"{value:.3f}"

    def row(name, m, plain_ratio, sym_ratio):
        cells = [name, str(m["n"]), f"{m['med_err']:.2f}", f"{m['acc_pi_6']:.3f}", plain_ratio]
        if sym:
            s = m["symmetry_aware"]
            cells += [f"{s['symmetric_fraction']:.3f}", f"{s['acc_pi_6']:.3f}", sym_ratio]
        return "| " + " | ".join(cells) + " |"

    head = ["split", "n", "MedErr (deg)", "Acc_pi/6", "Acc_pi/6 / in-family"]
    if sym:
        head += ["symmetric models", "Acc_pi/6 up to symmetry", "up to symmetry / in-family"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            row("test (in-family)", test_metrics, "1", "1")]
    for name, m in scored.items():
        rows.append(row(name, m, ratio(m["acc_pi_6_ratio"]),
                        ratio(m.get("symmetry_aware", {}).get("acc_pi_6_ratio"))))
    note = ("" if not sym else
            "\n'Up to symmetry' scores each image against the nearest pose that looks the same "
            "(a backless square stool has four fronts; `shapes.symmetry`); 'symmetric models' "
            "is the fraction of images whose model has such a symmetry.\n")
    return ("\nShifted test splits (test_ood: held-out styles; test_appearance: "
            "held-out textures, lights and photographs):\n\n" + "\n".join(rows) + "\n" + note)


MODE_LABELS = {"correct": "correct", "failed_near": "near", "failed_depth_reversal":
               "twin 180 - a", "failed_quarter_exact": "quarter, exact", "failed_quarter_other":
               "quarter, other", "failed_half_exact": "half, exact", "failed_half_other":
               "half, other", "whole_turn": "whole turns"}


def error_modes_cells(m: Mapping[str, Any]) -> list[str]:
    """One split's error-mode cells (``metrics.azimuth_error_modes``), in ``ERROR_MODES``
    order and then the whole turns; a failure mode's chance rate follows in parentheses."""
    chance = m.get("chance", {})
    return [f"{m[k]:.3f}" + (f" ({chance[k]:.3f})" if k in chance else "")
            for k in (*ERROR_MODES, "whole_turn")]


def error_modes_markdown(modes: Mapping[str, Mapping[str, Any]]) -> str:
    """The table of each scored split's error modes (``metrics.azimuth_error_modes``)."""
    labels = [MODE_LABELS[k] for k in (*ERROR_MODES, "whole_turn")]
    head = ("| split | n | " + " | ".join(labels) + " |\n|---|---:|"
            + "---:|" * len(labels) + "\n")
    rows = "".join(f"| {split} | {m['n']} | " + " | ".join(error_modes_cells(m)) + " |\n"
                   for split, m in modes.items())
    return ("\nError modes (fractions of each split's images, plain labels, not up to symmetry; "
            "in parentheses, the fraction a failure with a random azimuth offset would give). "
            "A failure (error >= pi/6) off by under 45 degrees in azimuth is near; the others "
            "are, by the first rule that holds, the depth-reversal twin (within 20 degrees of "
            "180 - a), an exact quarter turn (within 20 of +-90), an exact half turn (within 20 "
            "of 180), or the rest of their quarter-turn (45-135) or half-turn bin. Whole turns: "
            "twin + exact quarter + exact half (`azimuth_offsets.png`):\n\n" + head + rows)


def plot_split(name: str, images: np.ndarray, predictions: Mapping[str, np.ndarray],
               metrics: Mapping[str, Any], confidence: Mapping[str, Any], out_dir: Path
               ) -> list[Path]:
    """The Acc-theta curve, the best and worst predictions and the reliability diagram."""
    pred, true, errors = predictions["predicted"], predictions["true"], predictions["error_deg"]
    conf = predictions["confidence"]
    correct = errors < calibration.THRESHOLD_DEG
    return [
        plots.plot_acc_curves({name: metrics["acc_curve"]}, out_dir / "acc_theta.png"),
        plots.plot_best_and_worst(images, pred, true, errors, out_dir / "predictions.png",
                                  k=NUM_BEST_WORST),
        plots.plot_reliability(
            calibration.reliability_table(conf, correct),
            calibration.accuracy_vs_coverage(conf, correct, np.linspace(0.05, 1.0, 20)),
            out_dir / "reliability.png", ece=confidence["ece"],
            calibrated=confidence["calibrated"]),
    ]


def plot_correspondence_overlays(images: np.ndarray, maps: np.ndarray,
                                 templates: Mapping[str, np.ndarray], out_dir: Path,
                                 category: str, keypoints: np.ndarray | None = None,
                                 visible: np.ndarray | None = None,
                                 keypoint_ids: Sequence[int] = ()) -> list[Path]:
    """Figure-2a style PNGs: ``maps`` (K, h, w, m*N) of the first K ``images`` drawn for
    ``keypoint_ids``; ``keypoints`` (B, N, 2) and ``visible`` (B, N), when given, mark where
    each keypoint truly is in the query."""
    m, n = templates["keypoints"].shape[:2]
    schema = get_schema(category)
    paths = []
    for i, image in enumerate(images[:len(maps)]):
        per_view = maps[i].reshape(*maps.shape[1:3], m, n).transpose(2, 3, 0, 1)
        true_points = None
        if keypoints is not None:
            vis = np.ones(n, bool) if visible is None else np.asarray(visible[i], bool)
            true_points = [keypoints[i][kp] if vis[kp] else None for kp in keypoint_ids]
        paths.append(plots.plot_correspondence(
            image, per_view[:, list(keypoint_ids)], list(templates["image"]),
            list(templates["keypoints"]), list(keypoint_ids), out_dir / f"correspondence_{i}.png",
            keypoint_names=schema.names, true_points=true_points))
    return paths


def overlay_keypoint_ids(num_keypoints: int) -> list[int]:
    """The ``OVERLAY_KEYPOINTS`` keypoints the overlays draw, spread over the schema."""
    step = max(1, num_keypoints // OVERLAY_KEYPOINTS)
    return list(range(0, num_keypoints, step))[:OVERLAY_KEYPOINTS]


def write(workdir: str | Path, report: dict[str, Any], markdown: str) -> dict[str, Any]:
    """Write report.json and report.md (``workdir.write_report``); returns the report with
    its markdown added (as ``evaluate_workdir`` returns it)."""
    wd.write_report(workdir, report, markdown)
    return {**report, "markdown": markdown}
