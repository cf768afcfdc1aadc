r"""The paper's ablations on one class (chair by default), each a set of runs with a table and
a plot in ``<workdir>/<ablation>/``:

  views          m = 1..7 template views (the paper's Figure: Acc_pi/6 and MedErr vs m)
  query_branch   with and without L(I2) as the pose network's second input
  regime         N (real-like images only) vs D (plus clean renders of other instances)
  baseline       the method vs direct viewpoint classification at the same step budget
  labels         method vs baseline at 250, 1,000, 5,000 pose-labelled images (--labels)
  flip           stage 2 trained with and without the mirror flip (data.augment.flip_prob)

  python -m experiments.ablations --ablation=views --config=experiments/configs/quick.py \
      --workdir=runs/ablations [--seeds=0,1,2]

All runs of an ablation share one generated data set; runs whose stage 1 is identical reuse
the first run's trained descriptor network (its checkpoint is copied, so stage 1 is skipped).
``--finetuned_row`` (views, labels) adds the method with the encoder fine-tuned in stage 2.
A run that already finished with the same config (its report written) is read back, not
trained or scored again, so an interrupted ablation, or one given an extra row, resumes.
Every variant is compared with the first on the same test images: the table gives the
differences with 95% paired-bootstrap intervals, so that noise is not read as an effect.
User errors end as one line and exit status 2 (``--verbose``: with the traceback).
"""

import json
from pathlib import Path

from absl import app, flags

from experiments import cli
from experiments.ablation_plan import (ABLATIONS, apply_overrides, run_directory,
                                       shared_data_overrides, variants, write_seeded_summary,
                                       write_summary)
from mvkp_jax import pipeline, runtime
from mvkp_jax import workdir as wd

_CONFIG = cli.define_config_file("config", "experiments/configs/quick.py",
                                 "Base experiment config.", lock_config=False)
_WORKDIR = flags.DEFINE_string("workdir", "runs/ablations", "Root of the ablation runs.")
_ABLATION = flags.DEFINE_enum("ablation", "views", ABLATIONS, "Which ablation to run.")
_VIEWS = flags.DEFINE_list("views", ["1", "2", "3", "4", "5", "6", "7"], "m values (views).")
_LABELS = flags.DEFINE_list("labels", ["250", "1000", "5000"],
                            "Pose-labelled training images (--ablation=labels).")
_SEEDS = flags.DEFINE_list(
    "seeds", ["0"], "Training seeds of every variant. Variants that share stage 1 share it "
    "across seeds too (trained once, with the first seed), so their seeds vary stage 2 only; "
    "with several seeds the summary gives means, seed spreads and two-level intervals.")
_FINETUNED_ROW = flags.DEFINE_bool(
    "finetuned_row", False, "views and labels: also run the method with the encoder "
    "fine-tuned in stage 2 (pose.finetune_encoder=True) on the same stage 1.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    for name, values in (("views", _VIEWS.value), ("labels", _LABELS.value)):
        if not all(v.strip().isdigit() and int(v) >= 1 for v in values):
            raise app.UsageError(f"--{name} must be positive integers; got {values}")
    if not _SEEDS.value or not all(v.strip().isdigit() for v in _SEEDS.value):
        raise app.UsageError(f"--seeds must be non-negative integers; got {_SEEDS.value}")
    seeds = [int(v) for v in _SEEDS.value]
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    base = _CONFIG.value
    root = Path(_WORKDIR.value).resolve() / _ABLATION.value
    base.update_from_flattened_dict(shared_data_overrides(base, root))
    if _FINETUNED_ROW.value and _ABLATION.value not in ("views", "labels"):
        raise app.UsageError("--finetuned_row applies to --ablation=views or labels only")
    plan = variants(_ABLATION.value, _VIEWS.value, labels=_LABELS.value,
                    finetuned_row=_FINETUNED_ROW.value)
    if _ABLATION.value == "labels":
        _check_label_counts(base, root, plan, seeds, [int(n) for n in _LABELS.value])
    results, workdirs, first = {}, {}, None
    for seed in seeds:
        for name, overrides, shares_stage1 in plan:
            workdir = root / run_directory(name, seed if len(seeds) > 1 else None)
            if shares_stage1 and first is not None and not wd.checkpoints_dir(workdir).exists():
                wd.copy_stage(first, workdir, "descriptor")
            config = apply_overrides(base, {**overrides, "seed": seed})
            report = _finished_report(config, workdir)
            if report is None:
                report = pipeline.train_and_evaluate(config, workdir)
            else:
                print(f"{name}, seed {seed}: finished before, read from {workdir}")
            results.setdefault(name, []).append(report["per_class"][base.category])
            workdirs.setdefault(name, []).append(workdir)
            first = first or workdir
    if len(seeds) == 1:
        table = write_summary(root, _ABLATION.value, base,
                              {n: r[0] for n, r in results.items()},
                              {n: w[0] for n, w in workdirs.items()})
    else:
        table = write_seeded_summary(root, _ABLATION.value, base, workdirs, seeds)
    print(table)
    print(f"written: {root / 'table.md'}")


def _finished_report(config, workdir: Path) -> dict | None:
    """The evaluation report of a run that finished in ``workdir`` with exactly ``config``
    (its stored config.json equal, its report and test predictions written); else None."""
    report_file = wd.report_dir(workdir) / "report.json"
    if not (report_file.exists() and wd.predictions_path(workdir).exists()):
        return None
    stored = wd.read_stored_config(workdir)
    if stored != json.loads(config.to_json_best_effort(sort_keys=True)):
        return None
    return json.loads(report_file.read_text())


def _check_label_counts(base, root: Path, plan, seeds: list[int], labels: list[int]) -> None:
    """Fail before any training when an n of ``--labels`` exceeds the pose-labelled training
    images (generation drops a few images, so the count can be below data.num_train)."""
    from mvkp_jax.data.sources import prepare_data

    name, overrides, _ = plan[0]
    config = apply_overrides(base, {**overrides, "seed": seeds[0]})
    workdir = root / run_directory(name, seeds[0] if len(seeds) > 1 else None)
    available = len(prepare_data(config, workdir).pose_images(0))
    too_many = sorted(n for n in labels if n > available)
    if too_many:
        raise app.UsageError(f"--labels={','.join(map(str, too_many))}: the data has only "
                             f"{available} pose-labelled training images; use n <= {available}")


if __name__ == "__main__":
    cli.run(main)
