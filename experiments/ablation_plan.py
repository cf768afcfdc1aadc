"""What each ablation runs (variants as config overrides) and how its results are tabulated;
no flags, so importable anywhere."""

import json
from pathlib import Path

from mvkp_jax import evaluation, plots
from mvkp_jax.bootstrap import format_differences_table, paired_difference
from mvkp_jax.metrics import format_metrics_table

ABLATIONS = ("views", "query_branch", "regime", "baseline")


def variants(ablation: str, views=(1, 2, 3, 4, 5, 6, 7)) -> list[tuple[str, dict, bool]]:
    """(name, config overrides, shares stage 1 with the first variant) for an ablation."""
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; valid: {ABLATIONS}")
    if ablation == "views":
        return [(f"m={m}", {"model.num_views": int(m)}, True) for m in views]
    if ablation == "query_branch":
        return [("with L(I2)", {"model.pose.use_query_branch": True}, True),
                ("without L(I2)", {"model.pose.use_query_branch": False}, True)]
    if ablation == "regime":
        return [("N", {"data.regime": "N"}, False), ("D", {"data.regime": "D"}, False)]
    return [("method", {"method": "method"}, False), ("baseline", {"method": "baseline"}, False)]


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
    differences = {n: paired_difference(errors[n], errors[names[0]]) for n in names[1:]}
    table = format_metrics_table(results)
    if differences:
        table += "\n\n" + format_differences_table(names[0], differences)
    (root / "table.md").write_text(f"# Ablation: {ablation} ({config.category}, "
                                   f"config {config.name})\n\n{table}\n")
    (root / "results.json").write_text(json.dumps(
        {"metrics": results, f"minus {names[0]}": differences}, indent=2))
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
