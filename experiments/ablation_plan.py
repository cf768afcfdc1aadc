"""What each ablation runs (variants as config overrides) and how its results are tabulated;
no flags, so importable anywhere."""

from pathlib import Path

import numpy as np

from mvkp_jax import atomic, evaluation, plots
from mvkp_jax.bootstrap import (format_differences_table, paired_difference, seeded_difference,
                                seeded_interval)
from mvkp_jax.metrics import ACC_THRESHOLDS_DEG, format_metrics_table, viewpoint_metrics

ABLATIONS = ("views", "query_branch", "regime", "baseline", "labels")


def variants(ablation: str, views=(1, 2, 3, 4, 5, 6, 7), labels=(250, 1000, 5000)
             ) -> list[tuple[str, dict, bool]]:
    """(name, config overrides, shares stage 1 with the first variant) for an ablation.

    ``labels``: the method (sharing one stage 1, trained on every training image's
    keypoints) and the baseline, each trained on the first n pose-labelled images.
    """
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; valid: {ABLATIONS}")
    if ablation == "labels":
        return [row for n in labels for row in (
            (f"method n={int(n)}", {"method": "method", "data.num_pose_labels": int(n)}, True),
            (f"baseline n={int(n)}", {"method": "baseline", "data.num_pose_labels": int(n)},
             False))]
    if ablation == "views":
        return [(f"m={m}", {"model.num_views": int(m)}, True) for m in views]
    if ablation == "query_branch":
        return [("with L(I2)", {"model.pose.use_query_branch": True}, True),
                ("without L(I2)", {"model.pose.use_query_branch": False}, True)]
    if ablation == "regime":
        return [("N", {"data.regime": "N"}, False), ("D", {"data.regime": "D"}, False)]
    return [("method", {"method": "method"}, False), ("baseline", {"method": "baseline"}, False)]


def run_directory(name: str, seed: int | None = None) -> str:
    """The workdir name of a variant (and seed, when an ablation runs several)."""
    slug = name.replace(" ", "_").replace("=", "").replace("(", "").replace(")", "")
    return slug if seed is None else f"{slug}_seed{seed}"


def comparisons(ablation: str, names: list[str]) -> list[tuple[str, str]]:
    """(variant, reference) pairs an ablation's claims rest on: every variant against the
    first, except ``labels``, where each baseline is compared with the method at its n."""
    if ablation == "labels":
        return [(n, n.replace("baseline", "method")) for n in names if n.startswith("baseline")]
    return [(n, names[0]) for n in names[1:]]


def apply_overrides(config, overrides: dict):
    """A copy of ``config`` with dotted-path ``overrides`` set (unknown paths raise)."""
    config = config.copy_and_resolve_references()
    for dotted, value in overrides.items():
        node = config
        *path, leaf = dotted.split(".")
        for key in path:
            node = node[key]
        if leaf not in node:
            raise KeyError(f"config has no field {dotted!r}")
        node[leaf] = value
    return config


def write_summary(root: Path, ablation: str, config, results: dict, workdirs: dict) -> str:
    """Write ``table.md``, ``results.json`` and plots for finished variants; returns the table.

    ``results`` maps variant names (first = reference) to ``viewpoint_metrics`` outputs and
    ``workdirs`` to their evaluated workdirs, whose per-image test errors are compared with
    the reference's by paired bootstrap.
    """
    names = list(results)
    errors = {n: evaluation.load_predictions(workdirs[n])["error_deg"] for n in names}
    differences = {a if b == names[0] else f"{a} minus {b}": paired_difference(errors[a], errors[b])
                   for a, b in comparisons(ablation, names)}
    table = format_metrics_table(results)
    if differences:
        table += "\n\n" + format_differences_table(names[0], differences)
    atomic.write_text(root / "table.md", f"# Ablation: {ablation} ({config.category}, "
                                         f"config {config.name})\n\n{table}\n")
    atomic.write_json(root / "results.json",
                      {"metrics": results, f"minus {names[0]}": differences}, indent=2)
    if ablation == "views":
        xs = [int(n.split("=")[1]) for n in names]
        ci = [results[n].get("ci95", {}) for n in names]  # 95% bootstrap intervals
        plots.plot_metric_vs(xs, {"MedErr (deg)": [results[n]["med_err"] for n in names],
                                  "Acc_pi/6": [results[n]["acc_pi_6"] for n in names]},
                             root / "views.png", xlabel="m (template views)",
                             title=f"{config.category}: accuracy vs number of views "
                                   "(95% bootstrap intervals)",
                             intervals={"MedErr (deg)": [c.get("med_err") for c in ci],
                                        "Acc_pi/6": [c.get("acc_pi_6") for c in ci]})
    plots.plot_acc_curves({n: results[n]["acc_curve"] for n in names},
                          root / "acc_theta.png", title=f"{ablation} ablation")
    return table


def _fmt(d: dict, digits: int) -> str:
    value = d.get("value", d.get("difference"))
    sign = "+" if "difference" in d else ""
    return (f"{value:{sign}.{digits}f} [{d['low']:{sign}.{digits}f}, {d['high']:{sign}.{digits}f}]"
            f" (seed sd {d['seed_sd']:.{digits}f})")


def _per_seed(d: dict, digits: int) -> str:
    return ", ".join(f"{v:+.{digits}f}" for v in d["per_seed"])


def write_seeded_summary(root: Path, ablation: str, config, workdirs: dict[str, list],
                         seeds: list[int]) -> str:
    """``table.md``, ``results.json`` and plots of an ablation run with several seeds.

    ``workdirs`` maps variant names (first = reference) to their evaluated workdirs, one per
    seed in ``seeds`` order; all were scored on the same test images. Each variant gets its
    mean over seeds with a two-level (seeds x images) bootstrap interval and the seed-to-seed
    spread; each comparison (``comparisons``) the mean paired difference with its interval.
    """
    names = list(workdirs)
    errors = {n: np.stack([evaluation.load_predictions(w)["error_deg"] for w in workdirs[n]])
              for n in names}
    per_variant = {n: seeded_interval(errors[n]) for n in names}
    per_run = {n: [viewpoint_metrics(e) for e in errors[n]] for n in names}
    accs = {n: {k: [float(m[k]) for m in per_run[n]] for k in ACC_THRESHOLDS_DEG}
            for n in names}
    differences = {f"{a} minus {b}": seeded_difference(errors[a], errors[b])
                   for a, b in comparisons(ablation, names)}
    lines = [f"# Ablation: {ablation} ({config.category}, config {config.name}, "
             f"seeds {seeds}, {errors[names[0]].shape[1]} test images)", "",
             "Mean over seeds [95% two-level bootstrap interval: seeds and images] "
             "(seed-to-seed standard deviation):", "",
             "| variant | MedErr (deg) | Acc_pi/6 | Acc_pi/8 (mean) | Acc_pi/12 (mean) |",
             "|---|---:|---:|---:|---:|"]
    for n in names:
        v = per_variant[n]
        lines.append(f"| {n} | {_fmt(v['med_err'], 2)} | {_fmt(v['acc_pi_6'], 3)} | "
                     f"{np.mean(accs[n]['acc_pi_8']):.3f} | "
                     f"{np.mean(accs[n]['acc_pi_12']):.3f} |")
    if differences:
        lines += ["", "Paired differences, mean over seeds [95% two-level interval] "
                  "(sd of the per-seed differences), and each seed's own difference:", "",
                  "| comparison | MedErr (deg) | Acc_pi/6 | per seed: MedErr "
                  "| per seed: Acc_pi/6 |", "|---|---:|---:|---:|---:|"]
        lines += [f"| {k} | {_fmt(d['med_err'], 2)} | {_fmt(d['acc_pi_6'], 3)} | "
                  f"{_per_seed(d['med_err'], 2)} | {_per_seed(d['acc_pi_6'], 3)} |"
                  for k, d in differences.items()]
    table = "\n".join(lines)
    atomic.write_text(root / "table.md", table + "\n")
    atomic.write_json(root / "results.json",
                      {"seeds": seeds, "variants": per_variant, "accuracies_per_seed": accs,
                       "differences": differences,
                       "workdirs": {n: [str(w) for w in ws] for n, ws in workdirs.items()}},
                      indent=2)
    curves = {n: viewpoint_metrics(errors[n].ravel())["acc_curve"] for n in names}
    plots.plot_acc_curves(curves, root / "acc_theta.png",
                          title=f"{ablation} ablation (all seeds pooled)")
    if ablation == "views":
        xs = [int(n.split("=")[1]) for n in names]
        plots.plot_metric_vs(
            xs, {"MedErr (deg)": [per_variant[n]["med_err"]["value"] for n in names],
                 "Acc_pi/6": [per_variant[n]["acc_pi_6"]["value"] for n in names]},
            root / "views.png", xlabel="m (template views)",
            title=f"{config.category}: accuracy vs number of views (mean of {len(seeds)} "
                  "seeds, 95% two-level intervals)",
            intervals={k: [(per_variant[n][m]["low"], per_variant[n][m]["high"])
                           for n in names]
                       for k, m in (("MedErr (deg)", "med_err"), ("Acc_pi/6", "acc_pi_6"))})
    if ablation == "labels":
        counts = sorted({int(n.split("=")[1]) for n in names})
        series = {f"{kind} {label}": [per_variant[f"{kind} n={c}"][m]["value"] for c in counts]
                  for kind in ("method", "baseline")
                  for label, m in (("MedErr (deg)", "med_err"), ("Acc_pi/6", "acc_pi_6"))}
        plots.plot_metric_vs(counts, series, root / "labels.png",
                             xlabel="pose-labelled training images",
                             title=f"{config.category}: method vs baseline by pose labels "
                                   f"(mean of {len(seeds)} seeds)")
    return table
