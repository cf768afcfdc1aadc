r"""How well trained models fit their own training images, beside their held-out ones.

  python -m experiments.fit_gap --workdirs=runs/cpu_full_s0 --output=runs/fit_gap.md
  python -m experiments.fit_gap --workdirs=runs/a,runs/b --splits=train,test_ood,test \
      --num_images=720 --output=fit.md

A model that misses the accuracy it needs on the very images it was trained on is short of
capacity or steps, and more data or invariance will not lift it; one that fits them and
fails on held-out images is short of data or invariance. Per workdir and split (its own
data set's ``--splits``; the last is the one the others are compared with), a seeded sample
of ``--num_images`` images is scored with the workdir's model as ``PoseEstimator`` loads it
(test-time flip and calibration as configured): Acc_pi/6 and MedErr with 95% intervals over
the objects shown, each split's Acc_pi/6 minus the last split's (each resampled on its own),
and the error modes (``metrics.azimuth_error_modes``: correct, or failed near, as the
depth-reversal twin, an exact or other quarter turn, an exact or other half turn, each with
its chance rate). ``--predictions_dir`` also saves the per-image predictions. Training images are scored as rendered, without
the augmentations of training. Nothing is written into the workdirs; ``--output`` and its
``.json`` twin are written atomically (existing files only with ``--overwrite``).
"""

from __future__ import annotations

import sys

from absl import app, flags

from experiments import cli
from experiments.fit_gap_plan import fit_gap, format_table, predictions_path
from mvkp_jax import atomic, runtime
from mvkp_jax.data.synthetic_format import ALL_SPLITS

_WORKDIRS = flags.DEFINE_list("workdirs", None, "Trained and evaluated workdirs.",
                              required=True)
_SPLITS = flags.DEFINE_list("splits", ["train", "val", "test"], "Splits of each workdir's "
                            "own data to score; the last is the reference of the others.")
_NUM_IMAGES = flags.DEFINE_integer("num_images", 720, "Images sampled from each split (all "
                                   "of a smaller split).", lower_bound=1)
_SEED = flags.DEFINE_integer("seed", 0, "Seed of the samples.")
_OUTPUT = flags.DEFINE_string("output", "fit_gap.md", "Markdown table to write (and .json).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
_PREDICTIONS_DIR = flags.DEFINE_string(
    "predictions_dir", "", "Also save each workdir's per-image predictions of each split to "
    "<dir>/<k>_<workdir name>/<split>.npz (predicted, true, error_deg, instance, index: the "
    "sampled images' indices in the split); '' saves none.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    unknown = [s for s in _SPLITS.value if s not in ALL_SPLITS]
    if unknown or not _SPLITS.value or len(set(_SPLITS.value)) < len(_SPLITS.value):
        raise app.UsageError(f"--splits must name distinct splits of {ALL_SPLITS}; got "
                             f"{_SPLITS.value}")
    outputs = cli.table_outputs(_OUTPUT.value, _OVERWRITE.value)
    cli.existing_workdirs(_WORKDIRS.value)
    saved = [predictions_path(_PREDICTIONS_DIR.value, i, w, s)
             for i, w in enumerate(_WORKDIRS.value, 1) for s in _SPLITS.value
             ] if _PREDICTIONS_DIR.value else []
    if not _OVERWRITE.value and any(p.exists() for p in saved):
        raise app.UsageError(f"{next(p for p in saved if p.exists())} exists (--overwrite "
                             "replaces it)")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    results = {}
    for i, workdir in enumerate(_WORKDIRS.value, 1):
        print(f"[{i}/{len(_WORKDIRS.value)}] {workdir}", file=sys.stderr, flush=True)
        try:
            results[workdir] = fit_gap(workdir, _SPLITS.value, sample_size=_NUM_IMAGES.value,
                                       seed=_SEED.value, keep_predictions=bool(saved))
        except (ValueError, FileNotFoundError) as err:
            raise app.UsageError(f"{workdir}: {err}") from err
        for split, scored in results[workdir].items():
            if saved:
                path = predictions_path(_PREDICTIONS_DIR.value, i, workdir, split)
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic.save_npz(path, scored.pop("predictions"))
    cli.write_table(outputs, {"splits": _SPLITS.value, "num_images": _NUM_IMAGES.value,
                              "seed": _SEED.value, "results": results},
                    "Fit to the training images against held-out ones", format_table(results))


if __name__ == "__main__":
    cli.run(main)
