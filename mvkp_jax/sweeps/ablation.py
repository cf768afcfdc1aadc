"""The paper's ablations on one class (``experiments.sweep --plan=<ablation>``), each a set of
full runs (both stages) with a table and a plot:

  views          m = 1..7 template views (the paper's Figure: Acc_pi/6 and MedErr vs m)
  query_branch   with and without L(I2) as the pose network's second input
  regime         N (real-like images only) vs D (plus clean renders of other instances)
  baseline       the method vs direct viewpoint classification at the same step budget
  labels         method vs baseline at 250, 1,000, 5,000 pose-labelled images
  flip           stage 2 trained with and without the mirror flip (data.augment.flip_prob)
  variants       any ``sweeps.variants`` specs (name:key=value,...), the first the reference

All runs of a plan share one generated data set; runs whose stage 1 is identical reuse the
first run's trained descriptor network (``sweeps.sharing``: its checkpoint is copied, so
stage 1 is skipped). A run that already finished with the same config (its report written)
is read back, not trained or scored again, so an interrupted plan, or one given an extra
row, resumes. Every variant is compared with the first on the same test images: the table
gives the differences with 95% paired-bootstrap intervals, so that noise is not read as an
effect.
"""

import json
from pathlib import Path

import numpy as np

from mvkp_jax import atomic, evaluation, pipeline, plots
from mvkp_jax import workdir as wd
from mvkp_jax.bootstrap import (format_differences_table, paired_difference,
                                seeded_curve_difference, seeded_difference, seeded_interval)
from mvkp_jax.errors import UserError
from mvkp_jax.metrics import ACC_THRESHOLDS_DEG, format_metrics_table, viewpoint_metrics
from mvkp_jax.scoring import paired_groups
from mvkp_jax.sweeps.sharing import plan_sharing

ABLATIONS = ("views", "query_branch", "regime", "baseline", "labels", "flip")


FINETUNED = "fine-tuned"  # the name tag of a variant whose stage 2 also trains the encoder


def variants(ablation: str, views=(1, 2, 3, 4, 5, 6, 7), labels=(250, 1000, 5000), *,
             finetuned_row: bool = False) -> list[tuple[str, dict, bool]]:
    """(name, config overrides, shares stage 1 with the first variant) for an ablation.

    ``labels``: the method (sharing one stage 1, trained on every training image's
    keypoints) and the baseline, each trained on the first n pose-labelled images.
    ``finetuned_row`` (views and labels): also the method with the encoder fine-tuned in
    stage 2 (``pose.finetune_encoder``; the paper freezes it), on the same stage 1, named
    "m=3 fine-tuned" or "method fine-tuned n=1000".
    """
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; valid: {ABLATIONS}")
    if finetuned_row and ablation not in ("views", "labels"):
        raise ValueError(f"finetuned_row applies to the views and labels ablations, "
                         f"not {ablation!r}")
    return _with_sharing(_rows(ablation, views, labels, finetuned_row))


def custom_variants(specs) -> list[tuple[str, dict, bool]]:
    """(name, overrides, shares stage 1) of ``sweeps.variants.Variant`` s, the first the
    reference (the ``variants`` plan)."""
    if any(v.time_factor != 1.0 for v in specs):
        raise UserError("@time applies to --plan=capacity only")
    return _with_sharing([(v.name, dict(v.overrides)) for v in specs])


def _with_sharing(rows: list[tuple[str, dict]]) -> list[tuple[str, dict, bool]]:
    shares = plan_sharing([overrides for _, overrides in rows])
    return [(name, overrides, share) for (name, overrides), share in zip(rows, shares)]


def _rows(ablation: str, views, labels, finetuned_row: bool) -> list[tuple[str, dict]]:
    tuned = {"pose.finetune_encoder": True}
    if ablation == "labels":
        rows = []
        for n in labels:
            counts = {"data.num_pose_labels": int(n)}
            rows.append((f"method n={int(n)}", {"method": "method", **counts}))
            if finetuned_row:
                rows.append((f"method {FINETUNED} n={int(n)}",
                             {"method": "method", **counts, **tuned}))
            rows.append((f"baseline n={int(n)}", {"method": "baseline", **counts}))
        return rows
    if ablation == "views":
        rows = [(f"m={m}", {"model.num_views": int(m)}) for m in views]
        if finetuned_row:
            rows += [(f"m={m} {FINETUNED}", {"model.num_views": int(m), **tuned})
                     for m in views]
        return rows
    if ablation == "query_branch":
        return [("with L(I2)", {"model.pose.use_query_branch": True}),
                ("without L(I2)", {"model.pose.use_query_branch": False})]
    if ablation == "flip":  # the training-time mirror flip, stage 2 only (train.augment)
        return [("no flip", {"data.augment.flip_prob": 0.0}),
                ("flip 0.5", {"data.augment.flip_prob": 0.5})]
    if ablation == "regime":
        return [("N", {"data.regime": "N"}), ("D", {"data.regime": "D"})]
    return [("method", {"method": "method"}), ("baseline", {"method": "baseline"})]


def swept_value(name: str) -> int:
    """The m or n of a views or labels variant name ("m=3", "method fine-tuned n=1000")."""
    return int(name.split("=")[1].split()[0])


def run_directory(name: str, seed: int | None = None) -> str:
    """The workdir name of a variant (and seed, when an ablation runs several)."""
    slug = name.replace(" ", "_").replace("=", "").replace("(", "").replace(")", "")
    return slug if seed is None else f"{slug}_seed{seed}"


def comparisons(ablation: str, names: list[str]) -> list[tuple[str, str]]:
    """(variant, reference) pairs an ablation's claims rest on: every variant against the
    first, except ``labels``, where each baseline is compared with each method variant at its
    n, and fine-tuned views rows, compared with the first fine-tuned row (the views effect
    with the encoder trained)."""
    if ablation == "labels":
        return [(b, m) for b in names if b.startswith("baseline")
                for m in names if m.startswith("method") and swept_value(m) == swept_value(b)]
    tuned = [n for n in names if n.endswith(FINETUNED)]
    return ([(n, names[0]) for n in names[1:] if n not in tuned]
            + [(n, tuned[0]) for n in tuned[1:]])


def shared_data_overrides(base, root: Path) -> dict[str, str]:
    """``{"data.root": <root>/data/<category>}`` when ``base`` generates its synthetic data
    (so every variant of a comparison trains and is scored on one data set), else ``{}``."""
    if not base.data.root and base.data.source == "synthetic":
        return {"data.root": str(Path(root) / "data" / base.category)}
    return {}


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


def resampled(groups: np.ndarray | None, num_images: int) -> str:
    """What an interval resampled, for a table's caption: "the 40 objects of the 320 test
    images", or "the 320 test images" where ``groups`` is None."""
    if groups is None:
        return f"the {num_images} test images"
    return f"the {np.unique(groups).size} objects of the {num_images} test images"


def write_summary(root: Path, ablation: str, config, results: dict, workdirs: dict) -> str:
    """Write ``table.md``, ``results.json`` and plots for finished variants; returns the table.

    ``results`` maps variant names (first = reference) to ``viewpoint_metrics`` outputs and
    ``workdirs`` to their evaluated workdirs, whose per-image test errors are compared with
    the reference's by paired bootstrap.
    """
    names = list(results)
    predictions = {n: evaluation.load_predictions(workdirs[n]) for n in names}
    errors = {n: p["error_deg"] for n, p in predictions.items()}
    groups = paired_groups(predictions)
    differences = {a if b == names[0] else f"{a} minus {b}":
                   paired_difference(errors[a], errors[b], groups=groups)
                   for a, b in comparisons(ablation, names)}
    table = format_metrics_table(results)
    if differences:
        table += (f"\n\nPaired differences, 95% bootstrap intervals "
                  f"resampling {resampled(groups, errors[names[0]].size)}:\n\n"
                  + format_differences_table(names[0], differences))
    atomic.write_text(root / "table.md", f"# Ablation: {ablation} ({config.category}, "
                                         f"config {config.name})\n\n{table}\n")
    atomic.write_json(root / "results.json",
                      {"metrics": results, f"minus {names[0]}": differences,
                       "intervals_resample": resampled(groups, errors[names[0]].size)},
                      indent=2)
    if ablation in ("views", "labels"):
        ci = {n: results[n].get("ci95", {}) for n in names}  # 95% bootstrap intervals
        _plot_sweep(root, ablation, config, names,
                    value=lambda n, m: results[n][m], bounds=lambda n, m: ci[n].get(m),
                    about="95% bootstrap intervals")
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
    predictions = {f"{n} ({w})": evaluation.load_predictions(w) for n in names
                   for w in workdirs[n]}
    groups = paired_groups(predictions)
    errors = {n: np.stack([predictions[f"{n} ({w})"]["error_deg"] for w in workdirs[n]])
              for n in names}
    per_variant = {n: seeded_interval(errors[n], groups=groups) for n in names}
    per_run = {n: [viewpoint_metrics(e) for e in errors[n]] for n in names}
    accs = {n: {k: [float(m[k]) for m in per_run[n]] for k in ACC_THRESHOLDS_DEG}
            for n in names}
    pairs = comparisons(ablation, names)
    differences = {f"{a} minus {b}": seeded_difference(errors[a], errors[b], groups=groups)
                   for a, b in pairs}
    num_images = errors[names[0]].shape[1]
    lines = [f"# Ablation: {ablation} ({config.category}, config {config.name}, "
             f"seeds {seeds}, {num_images} test images)", "",
             "Mean over seeds [95% two-level bootstrap interval: resampling the seeds and, "
             f"independently, {resampled(groups, num_images)}] "
             "(seed-to-seed standard deviation):", "",
             "| variant | MedErr (deg) | Acc_pi/6 | Acc_pi/8 | Acc_pi/12 |",
             "|---|---:|---:|---:|---:|"]
    for n in names:
        v = per_variant[n]
        lines.append(f"| {n} | {_fmt(v['med_err'], 2)} | {_fmt(v['acc_pi_6'], 3)} | "
                     f"{_fmt(v['acc_pi_8'], 3)} | {_fmt(v['acc_pi_12'], 3)} |")
    if differences:
        lines += ["", "Paired differences, mean over seeds [95% two-level interval] "
                  "(sd of the per-seed differences), and each seed's own difference:", "",
                  "| comparison | MedErr (deg) | Acc_pi/6 | per seed: MedErr "
                  "| per seed: Acc_pi/6 |", "|---|---:|---:|---:|---:|"]
        lines += [f"| {k} | {_fmt(d['med_err'], 2)} | {_fmt(d['acc_pi_6'], 3)} | "
                  f"{_per_seed(d['med_err'], 2)} | {_per_seed(d['acc_pi_6'], 3)} |"
                  for k, d in differences.items()]
        lines += ["", "Precision (the paper's Acc_pi/8 and Acc_pi/12 table), the same paired "
                  "differences; `acc_theta_differences.png` draws them along the whole curve:",
                  "", "| comparison | Acc_pi/8 | Acc_pi/12 | per seed: Acc_pi/8 "
                  "| per seed: Acc_pi/12 |", "|---|---:|---:|---:|---:|"]
        lines += [f"| {k} | {_fmt(d['acc_pi_8'], 3)} | {_fmt(d['acc_pi_12'], 3)} | "
                  f"{_per_seed(d['acc_pi_8'], 3)} | {_per_seed(d['acc_pi_12'], 3)} |"
                  for k, d in differences.items()]
    curve_differences = {f"{a} minus {b}": seeded_curve_difference(errors[a], errors[b],
                                                                    groups=groups)
                         for a, b in pairs}
    table = "\n".join(lines)
    atomic.write_text(root / "table.md", table + "\n")
    atomic.write_json(root / "results.json",
                      {"seeds": seeds, "intervals_resample": resampled(groups, num_images),
                       "variants": per_variant, "accuracies_per_seed": accs,
                       "differences": differences, "curve_differences": curve_differences,
                       "workdirs": {n: [str(w) for w in ws] for n, ws in workdirs.items()}},
                      indent=2)
    curves = {n: viewpoint_metrics(errors[n].ravel())["acc_curve"] for n in names}
    plots.plot_acc_curves(curves, root / "acc_theta.png",
                          title=f"{ablation} ablation (all seeds pooled)")
    if curve_differences:
        plots.plot_curve_differences(
            curve_differences, root / "acc_theta_differences.png",
            title=f"{ablation}: Acc_theta differences (mean of {len(seeds)} seeds, 95% "
                  "two-level bands)")
    if ablation in ("views", "labels"):
        _plot_sweep(root, ablation, config, names,
                    value=lambda n, m: per_variant[n][m]["value"],
                    bounds=lambda n, m: (per_variant[n][m]["low"], per_variant[n][m]["high"]),
                    about=f"mean of {len(seeds)} seeds, 95% two-level intervals")
    return table


def _plot_sweep(root: Path, ablation: str, config, names: list[str], *, value, bounds,
                about: str) -> Path:
    """``views.png`` (MedErr and Acc_pi/6 against m) or ``labels.png`` (against n), one line
    per kind of variant (frozen / fine-tuned; method / method fine-tuned / baseline), each
    point with its interval; ``value(name, metric)`` and ``bounds(name, metric)`` read them."""
    def kind(name: str) -> str:
        if ablation == "views":
            return FINETUNED if name.endswith(FINETUNED) else "frozen encoder"
        return name.rsplit(" n=", 1)[0]

    xs = sorted({swept_value(n) for n in names})
    kinds = list(dict.fromkeys(kind(n) for n in names))
    by_point = {(kind(n), swept_value(n)): n for n in names}
    panels, intervals = {}, {}
    for label, metric in (("MedErr (deg)", "med_err"), ("Acc_pi/6", "acc_pi_6")):
        panels[label], intervals[label] = {}, {}
        for k in kinds:
            points = [by_point.get((k, x)) for x in xs]
            panels[label][k] = [np.nan if n is None else value(n, metric) for n in points]
            intervals[label][k] = [None if n is None else bounds(n, metric) for n in points]
    if ablation == "views":
        path, xlabel, what = root / "views.png", "m (template views)", "number of views"
    else:
        path, xlabel, what = root / "labels.png", "pose-labelled training images", "pose labels"
    return plots.plot_lines_vs(xs, panels, path, xlabel=xlabel, intervals=intervals,
                               title=f"{config.category}: accuracy vs {what} ({about})")


def run(ablation: str, base, root: Path, plan: list[tuple[str, dict, bool]],
        seeds: list[int]) -> str:
    """Train and evaluate every (seed, variant) of ``plan`` in ``root`` (reading back runs
    that finished with the same config), then write the summary (``write_summary``, or
    ``write_seeded_summary`` with several seeds); returns its table. Variants that share
    stage 1 share it across seeds too (trained once, with the first seed)."""
    if ablation == "labels":
        check_label_counts(base, root, plan, seeds,
                           [int(o["data.num_pose_labels"]) for _, o, _ in plan])
    results, workdirs, first = {}, {}, None
    for seed in seeds:
        for name, overrides, shares_stage1 in plan:
            workdir = root / run_directory(name, seed if len(seeds) > 1 else None)
            if shares_stage1 and first is not None and not wd.checkpoints_dir(workdir).exists():
                wd.copy_stage(first, workdir, "descriptor")
            config = apply_overrides(base, {**overrides, "seed": seed})
            report = finished_report(config, workdir)
            if report is None:
                report = pipeline.train_and_evaluate(config, workdir)
            else:
                print(f"{name}, seed {seed}: finished before, read from {workdir}")
            results.setdefault(name, []).append(report["per_class"][base.category])
            workdirs.setdefault(name, []).append(workdir)
            first = first or workdir
    if len(seeds) == 1:
        return write_summary(root, ablation, base, {n: r[0] for n, r in results.items()},
                             {n: w[0] for n, w in workdirs.items()})
    return write_seeded_summary(root, ablation, base, workdirs, seeds)


def finished_report(config, workdir: Path) -> dict | None:
    """The evaluation report of a run that finished in ``workdir`` with exactly ``config``
    (its stored config.json equal, its report and test predictions written); else None."""
    report_file = wd.report_dir(workdir) / "report.json"
    if not (report_file.exists() and wd.predictions_path(workdir).exists()):
        return None
    stored = wd.read_stored_config(workdir)
    if stored != json.loads(config.to_json_best_effort(sort_keys=True)):
        return None
    return json.loads(report_file.read_text())


def check_label_counts(base, root: Path, plan, seeds: list[int], labels: list[int]) -> None:
    """Raise ``UserError`` before any training when an n of ``labels`` exceeds the
    pose-labelled training images (generation drops a few images, so the count can be
    below data.num_train)."""
    from mvkp_jax.data.sources import prepare_data

    name, overrides, _ = plan[0]
    config = apply_overrides(base, {**overrides, "seed": seeds[0]})
    workdir = root / run_directory(name, seeds[0] if len(seeds) > 1 else None)
    available = len(prepare_data(config, workdir).pose_images(0))
    too_many = sorted(set(n for n in labels if n > available))
    if too_many:
        raise UserError(f"--labels={','.join(map(str, too_many))}: the data has only "
                        f"{available} pose-labelled training images; use n <= {available}")

