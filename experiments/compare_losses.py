r"""Stage-1 losses side by side: each variant trains the descriptor network on the same data
with the same seed and budget, then all are scored on the same held-out images.

  python -m experiments.compare_losses --config=experiments/configs/cpu_full.py \
      --losses=contrastive,contrastive_paper,triplet_hardest,infonce \
      --supervision=skeleton,dense --workdir=runs/compare_losses

  # a research loss from outside the package (same signature as losses.contrastive):
  python -m experiments.compare_losses --losses=contrastive,mypkg.mylosses:my_loss

Writes ``<workdir>/table.md``, ``results.json`` and ``compare.png`` (PCK at 4/8/16 px,
keypoint identity and view distinctness per variant, with 95% intervals), plus each
variant's run in ``<workdir>/<variant>/`` with its ``descriptor_report/``. Differences from
the first variant come with paired-bootstrap intervals over the same test images.
Re-running resumes unfinished variants. User errors end as one line and exit status 2.
"""

from __future__ import annotations

from pathlib import Path

from absl import app, flags

from experiments import cli
from experiments.ablation_plan import apply_overrides, shared_data_overrides
from experiments.compare_plan import summarise, variant_name
from mvkp_jax import losses, pipeline, runtime
from mvkp_jax import workdir as wd
from mvkp_jax.errors import UserError

_CONFIG = cli.define_config_file("config", "experiments/configs/default.py",
                                 "Base experiment config.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", "runs/compare_losses", "Root of the runs.")
_LOSSES = flags.DEFINE_list("losses", ["contrastive", "contrastive_paper", "triplet_hardest",
                                       "infonce"],
                            "Loss names (losses.LOSSES) or import paths 'module:callable'.")
_SUPERVISION = flags.DEFINE_list("supervision", ["skeleton"],
                                 "Correspondences per pair: skeleton (the paper), dense.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    base = _CONFIG.value
    for sup in _SUPERVISION.value:
        if sup not in pipeline.SUPERVISIONS:
            raise UserError(f"--supervision {sup!r}: valid: {pipeline.SUPERVISIONS}")
    for loss in _LOSSES.value:  # an import path that does not load fails before any training
        losses.get_loss(loss)
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    root = Path(_WORKDIR.value).resolve()
    overrides = shared_data_overrides(base, root)
    results, per_image = {}, {}
    import numpy as np
    for sup in _SUPERVISION.value:
        for loss in _LOSSES.value:
            name = variant_name(loss, sup)
            config = apply_overrides(base, {**overrides, "descriptor.loss": loss,
                                            "descriptor.supervision": sup})
            workdir = root / name
            results[name] = pipeline.train_and_evaluate(config, workdir, stages="descriptor")
            per_image[name] = wd.load_npz(wd.descriptor_report_dir(workdir) / "per_image.npz")
            print(f"{name}: PCK@8 {results[name]['pck_8']['value']:.3f}, identity "
                  f"{results[name]['keypoint_identity']['value']:.3f}", flush=True)
    table = summarise(root, results, per_image,
                      f"Stage-1 losses ({base.category}, config {base.name}, "
                      f"{int(base.descriptor.steps)} steps, seed {int(base.seed)})")
    print(table)
    print(f"written: {root / 'table.md'}")


if __name__ == "__main__":
    cli.run(main)
