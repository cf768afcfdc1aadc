"""The paper's ablations on one class (chair by default), each a set of runs with a table and
a plot in ``<workdir>/<ablation>/``:

  views          m = 1..7 template views (the paper's Figure: Acc_pi/6 and MedErr vs m)
  query_branch   with and without L(I2) as the pose network's second input
  regime         N (real-like images only) vs D (plus clean renders of other instances)
  baseline       the method vs direct viewpoint classification at the same step budget

  python -m experiments.ablations --ablation=views --config=experiments/configs/quick.py \
      --workdir=runs/ablations

All runs of an ablation share one generated data set; runs whose stage 1 is identical reuse
the first run's trained descriptor network (its checkpoint is copied, so stage 1 is skipped).
"""

import json
import shutil
from pathlib import Path

from absl import app, flags
from ml_collections import config_flags

from mvkp_jax import pipeline, plots, runtime
from experiments.ablation_plan import ABLATIONS, apply_overrides, variants
from mvkp_jax.metrics import format_metrics_table

_CONFIG = config_flags.DEFINE_config_file("config", "experiments/configs/quick.py",
                                          "Base experiment config.", lock_config=False)
_WORKDIR = flags.DEFINE_string("workdir", "runs/ablations", "Root of the ablation runs.")
_ABLATION = flags.DEFINE_enum("ablation", "views", ABLATIONS, "Which ablation to run.")
_VIEWS = flags.DEFINE_list("views", ["1", "2", "3", "4", "5", "6", "7"], "m values (views).")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    base = _CONFIG.value
    root = Path(_WORKDIR.value).resolve() / _ABLATION.value
    data_root = root / "data" / base.category
    if not base.data.root and base.data.source == "synthetic":
        base.data.root = str(data_root)
    results, first = {}, None
    for i, (name, overrides, shares_stage1) in enumerate(variants(_ABLATION.value, _VIEWS.value)):
        workdir = root / name.replace(" ", "_").replace("=", "").replace("(", "").replace(")", "")
        if shares_stage1 and first is not None and not (workdir / "checkpoints").exists():
            shutil.copytree(first / "checkpoints" / "descriptor",
                            workdir / "checkpoints" / "descriptor")
        report = pipeline.train_and_evaluate(apply_overrides(base, overrides), workdir)
        results[name] = report["per_class"][base.category]
        first = first or workdir
    table = format_metrics_table(results)
    (root / "table.md").write_text(f"# Ablation: {_ABLATION.value} ({base.category}, "
                                   f"config {base.name})\n\n{table}\n")
    (root / "results.json").write_text(json.dumps(results, indent=2))
    names = list(results)
    if _ABLATION.value == "views":
        xs = [int(n.split("=")[1]) for n in names]
        plots.plot_metric_vs(xs, {"MedErr (deg)": [results[n]["med_err"] for n in names],
                                  "Acc_pi/6": [results[n]["acc_pi_6"] for n in names]},
                             root / "views.png", xlabel="m (template views)",
                             title=f"{base.category}: accuracy vs number of views")
    plots.plot_acc_curves({n: results[n]["acc_curve"] for n in names},
                          root / "acc_theta.png", title=f"{_ABLATION.value} ablation")
    print(table)
    print(f"written: {root / 'table.md'}")


if __name__ == "__main__":
    app.run(main)
