"""Stage-1 losses side by side (``experiments.sweep --plan=losses``): each variant (a loss
and a supervision) trains the descriptor network on the same data with the same seed and
budget, then all are scored on the same held-out images.

A loss is a name of ``losses.LOSSES`` or an import path ``module:callable`` (same signature
as ``losses.contrastive``). Each variant runs in ``<root>/<variant>/`` with its
``descriptor_report/``; ``<root>`` gets ``table.md``, ``results.json`` and ``compare.png``
(``descriptor_table.summarise``: PCK at 4/8/16 px, keypoint identity and view distinctness,
with 95% intervals, and paired differences from the first variant). Re-running resumes
unfinished variants.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from mvkp_jax import losses, pipeline
from mvkp_jax import workdir as wd
from mvkp_jax.errors import UserError
from mvkp_jax.sweeps.ablation import apply_overrides, shared_data_overrides
from mvkp_jax.sweeps.descriptor_table import summarise, variant_name


def check(loss_names: Sequence[str], supervisions: Sequence[str]) -> None:
    """Raise ``UserError`` for an unknown supervision and any error of a loss that does not
    load, before any training."""
    for sup in supervisions:
        if sup not in pipeline.SUPERVISIONS:
            raise UserError(f"--supervision {sup!r}: valid: {pipeline.SUPERVISIONS}")
    for loss in loss_names:
        losses.get_loss(loss)


def run(base, loss_names: Sequence[str], supervisions: Sequence[str], root: Path) -> str:
    """Train and score every (supervision, loss) variant in ``root``; returns the table."""
    check(loss_names, supervisions)
    overrides = shared_data_overrides(base, root)
    results, per_image = {}, {}
    for sup in supervisions:
        for loss in loss_names:
            name = variant_name(loss, sup)
            config = apply_overrides(base, {**overrides, "descriptor.loss": loss,
                                            "descriptor.supervision": sup})
            workdir = root / name
            results[name] = pipeline.train_and_evaluate(config, workdir, stages="descriptor")
            per_image[name] = wd.load_npz(wd.descriptor_report_dir(workdir) / "per_image.npz")
            print(f"{name}: PCK@8 {results[name]['pck_8']['value']:.3f}, identity "
                  f"{results[name]['keypoint_identity']['value']:.3f}", flush=True)
    return summarise(root, results, per_image,
                     f"Stage-1 losses ({base.category}, config {base.name}, "
                     f"{int(base.descriptor.steps)} steps, seed {int(base.seed)})")
