r"""Run a plan of trainings on one generated data set and tabulate them against the first.

  python -m experiments.sweep --plan=views --config=quick --workdir=runs/ablations \
      [--seeds=0,1,2]                                 # writes runs/ablations/views/
  python -m experiments.sweep --plan=variants --config=cpu_full --workdir=runs/ft \
      --variant=frozen:pose.finetune_encoder=False --variant=tuned:pose.finetune_encoder=True
  python -m experiments.sweep --plan=losses --config=default --workdir=runs/compare_losses \
      --losses=contrastive,infonce,mypkg.mylosses:my_loss --supervision=skeleton,dense
  python -m experiments.sweep --plan=capacity --config=quick --workdir=runs/capacity \
      --variant=base --variant=wide:model.encoder.width=0.5 --variant=base_x3:@time=3

Plans of full runs (both stages), each in ``<workdir>/<plan>/`` with ``table.md``,
``results.json`` and plots (``mvkp_jax.sweeps.ablation``): views (m = 1..7 template views,
``--views``), query_branch (with and without L(I2)), regime (N vs D), baseline (the method
vs direct viewpoint classification at the same step budget), labels (method vs baseline at
``--labels`` pose-labelled images), flip (stage 2 with and without the mirror flip) and
variants (``--variant`` specs ``name:key=value,...``, the first the reference).
``--finetuned_row`` (views, labels) adds the method with the encoder fine-tuned in stage 2.
Runs whose stage 1 is identical reuse the first run's trained descriptor network, by rule
(``mvkp_jax.sweeps.sharing``: a variant that sets only stage-2 fields), so stage 1 is
trained once; with several ``--seeds`` those variants share it across seeds too, and the
summary gives means, seed spreads and two-level intervals. A run that finished with the
same config is read back, so an interrupted plan, or one given an extra row, resumes.

Stage-1 plans, in ``<workdir>`` (table.md, results.json, compare.png: PCK at 4/8/16 px,
keypoint identity and view distinctness, with paired differences from the first variant):
losses (each of ``--losses`` with each ``--supervision``, same data, seed and budget;
``mvkp_jax.sweeps.losses``) and capacity (each ``--variant`` at the wall time the base's
``descriptor.steps`` take, from a ``--probe_steps`` rate probe per variant; ``@time=k``
gives k times it; ``budget.md`` lists steps, steps/s and parameters;
``mvkp_jax.sweeps.capacity``). Variants that override the data (another ``data.root`` or
``data.image_size``) are scored on other test images, so their table has no paired
differences.

``--config`` is a config file or a shipped config's name (``mvkp_jax.configs.NAMES``: quick,
cpu_full, ...). User errors end as one line and exit status 2 (``--verbose``: traceback).
"""

from pathlib import Path

from absl import app, flags

from mvkp_jax import cli, runtime
from mvkp_jax.errors import UserError
from mvkp_jax.sweeps import ablation, capacity, losses, variants

PLANS = (*ablation.ABLATIONS, "variants", "losses", "capacity")

_CONFIG = cli.define_config_file("config", "quick", "Base experiment config (a file, or a "
                                 "shipped config's name).", lock_config=False)
_WORKDIR = flags.DEFINE_string("workdir", "runs/sweep", "Root of the runs.")
_PLAN = flags.DEFINE_string("plan", "views", f"Which plan to run: {', '.join(PLANS)}.")
_VIEWS = flags.DEFINE_list("views", ["1", "2", "3", "4", "5", "6", "7"], "views: m values.")
_LABELS = flags.DEFINE_list("labels", ["250", "1000", "5000"],
                            "labels: pose-labelled training images.")
_SEEDS = flags.DEFINE_list(
    "seeds", ["0"], "Training seeds of every variant of a plan of full runs. Variants that "
    "share stage 1 share it across seeds too (trained once, with the first seed), so their "
    "seeds vary stage 2 only; with several seeds the summary gives means, seed spreads and "
    "two-level intervals.")
_FINETUNED_ROW = flags.DEFINE_bool(
    "finetuned_row", False, "views and labels: also run the method with the encoder "
    "fine-tuned in stage 2 (pose.finetune_encoder=True) on the same stage 1.")
_VARIANT = flags.DEFINE_multi_string(
    "variant", None, "variants, capacity: name:key=value,key=value config overrides, the "
    "first the reference; capacity: '@time=k' gives k times the base's wall time (default: "
    "mvkp_jax.sweeps.capacity.DEFAULT_VARIANTS).")
_LOSSES = flags.DEFINE_list("losses", ["contrastive", "contrastive_paper", "triplet_hardest",
                                       "infonce"],
                            "losses: loss names (losses.LOSSES) or import paths "
                            "'module:callable'.")
_SUPERVISION = flags.DEFINE_list("supervision", ["skeleton"],
                                 "losses: correspondences per pair: skeleton (the paper), dense.")
_PROBE_STEPS = flags.DEFINE_integer("probe_steps", 60, "capacity: steps of each variant's "
                                    "rate probe (logged every 10).")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    plan, base = _PLAN.value, _CONFIG.value
    if plan not in PLANS:
        raise app.UsageError(f"--plan must be one of {', '.join(PLANS)}; got {plan!r}")
    root = Path(_WORKDIR.value).resolve()
    if plan == "losses":
        losses.check(_LOSSES.value, _SUPERVISION.value)  # before any training
        _start()
        table = losses.run(base, _LOSSES.value, _SUPERVISION.value, root)
    elif plan == "capacity":
        specs = variants.parse_variants(_VARIANT.value or list(capacity.DEFAULT_VARIANTS))
        _start()
        table = capacity.run(base, specs, root, probe_steps=_PROBE_STEPS.value)
    else:
        root = root / plan
        table = _full_runs(plan, base, root)
    print(table)
    print(f"written: {root / 'table.md'}")


def _start() -> None:
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()


def _full_runs(plan: str, base, root: Path) -> str:
    for name, values in (("views", _VIEWS.value), ("labels", _LABELS.value)):
        if not all(v.strip().isdigit() and int(v) >= 1 for v in values):
            raise app.UsageError(f"--{name} must be positive integers; got {values}")
    if not _SEEDS.value or not all(v.strip().isdigit() for v in _SEEDS.value):
        raise app.UsageError(f"--seeds must be non-negative integers; got {_SEEDS.value}")
    if _FINETUNED_ROW.value and plan not in ("views", "labels"):
        raise app.UsageError("--finetuned_row applies to --plan=views or labels only")
    if plan == "variants":
        if not _VARIANT.value:
            raise UserError("--plan=variants needs --variant (one per run, the first the "
                            "reference)")
        rows = ablation.custom_variants(variants.parse_variants(_VARIANT.value))
    else:
        rows = ablation.variants(plan, _VIEWS.value, labels=_LABELS.value,
                                 finetuned_row=_FINETUNED_ROW.value)
    _start()
    base.update_from_flattened_dict(ablation.shared_data_overrides(base, root))
    return ablation.run(plan, base, root, rows, [int(v) for v in _SEEDS.value])


if __name__ == "__main__":
    cli.run(main)
