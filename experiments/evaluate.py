r"""Evaluate a trained workdir: its report, or the per-image predictions of chosen splits.

  python -m experiments.evaluate --workdir=runs/quick                 # report of test
  python -m experiments.evaluate --workdir=runs/quick --stage=descriptor
  python -m experiments.evaluate --workdir=runs/b --data_root=runs/a/data/chair --out=runs/b_on_a
  python -m experiments.evaluate --workdir=runs/quick --test_time_flip=both --out=runs/q_flip \
      --splits=test,test_ood,test_appearance
  python -m experiments.evaluate --workdir=runs/cpu_full_s0 --splits=train,val,test \
      --num_images=720 --out=runs/cpu_full_s0_fit

One split of train, val or test (default: test) gives the report: report.json, report.md,
``<split>_predictions.npz`` and PNG plots in ``report/``, the confidence calibrated on the
val split first (``calibration.json``); for test, each shifted split (test_ood,
test_appearance) beside it. Several splits, or ``--num_images``, give their per-image
predictions only (``report/<split>_predictions.npz``, with ``index``: a seeded sample of
``--num_images`` images of each, all with 0), scored by the model as it loads (its
calibration and test-time flip), and print each split's scores; ``experiments.analyze``
tabulates them.

Without ``--out`` the report is written into the workdir. With ``--out`` (a new folder)
nothing in the workdir is written: the checkpoints are read where they are and ``--out``
gets the config, ``evaluated_from.json`` and ``report/``, and reads as a workdir to
``experiments.analyze``. ``--data_root`` (needs ``--out``) scores another complete synthetic
set of the same category and image size, calibrated on its val split: two models trained on
different data are then scored on the same images. Its instances must be unseen by the
model, so a set made with the training set's seed is refused. ``--test_time_flip=both``
(needs ``--out``) scores twice, into ``<out>/flip_off`` and ``<out>/flip_on``.

``--stage=descriptor`` scores the trained stage-1 encoder again on the test split and rewrites
<workdir>/descriptor_report/ (PCK, keypoint and part identity, view distinctness, the
azimuth-gap tables and limits.png): for a run made before the report gained a measurement.
A synthetic set's shifted splits (held-out styles, held-out appearance) are scored with it:
their PCK and keypoint identity, and each one's ratio to the in-family test split.

User errors (no such workdir, an unfinished or corrupt one) end as one line and exit status 2.
"""

from pathlib import Path

from absl import app, flags

from mvkp_jax import cli, runtime
from mvkp_jax.data.synthetic_format import ALL_SPLITS
from mvkp_jax.workdir import load_config
from mvkp_jax.workdir_lock import WorkdirLock

REPORT_SPLITS = ("train", "val", "test")
FLIPS = {"config": None, "on": True, "off": False}

_WORKDIR = flags.DEFINE_string("workdir", None, "A trained experiment's workdir.", required=True)
_SPLITS = flags.DEFINE_list("splits", ["test"], "Splits to score: one of train, val, test "
                            "gives the report; several (or --num_images) their predictions "
                            "only (needs --out).")
_STAGE = flags.DEFINE_enum("stage", "pose", ["pose", "descriptor"],
                           "pose: the finished model's pose report; descriptor: the stage-1 "
                           "descriptor report (test split, and each shifted split against it).")
_FLIP = flags.DEFINE_enum("test_time_flip", "config", ["config", "on", "off", "both"],
                          "Predict from each image and its left-right mirror "
                          "(mvkp_jax.test_time_flip): config: as the workdir config's "
                          "pose.test_time_flip; both: score with and without it (needs --out). "
                          "The report refits the calibration to match.")
_DATA_ROOT = flags.DEFINE_string("data_root", None, "Score this complete synthetic set (the "
                                 "folder with meta.json) instead of the workdir's data; needs "
                                 "--out.")
_OUT = flags.DEFINE_string("out", None, "A new folder to write into instead of the workdir "
                           "(the model is read from the workdir).")
_NUM_IMAGES = flags.DEFINE_integer("num_images", 0, "Predictions only: images sampled from each "
                                   "split (all of a smaller split); 0: every image.",
                                   lower_bound=0)
_SEED = flags.DEFINE_integer("seed", 0, "Seed of the --num_images samples.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    splits, out = _SPLITS.value, _OUT.value
    if (not splits or len(set(splits)) < len(splits)
            or any(s not in ALL_SPLITS for s in splits)):
        raise app.UsageError(f"--splits must name distinct splits of {ALL_SPLITS}; got "
                             f"{','.join(splits)}")
    report = len(splits) == 1 and splits[0] in REPORT_SPLITS and not _NUM_IMAGES.value
    if out is None and (_DATA_ROOT.value or _FLIP.value == "both" or not report):
        raise app.UsageError("--data_root, --test_time_flip=both and predictions only "
                             "(several --splits, --num_images) write a new folder: give --out")
    if out is not None and Path(out).exists():
        raise app.UsageError(f"--out={out} exists: evaluate writes a new folder")
    if not Path(_WORKDIR.value).is_dir():
        raise app.UsageError(f"--workdir={_WORKDIR.value} is not a directory")
    if _STAGE.value == "descriptor" and (splits != ["test"] or out or _FLIP.value != "config"):
        raise app.UsageError("--stage=descriptor scores the test split and every shifted "
                             "split together (its report's 'By test split') into the "
                             "workdir: leave --splits, --out and --test_time_flip out")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    load_config(_WORKDIR.value)  # a workdir at all? (before the lock file is written there)
    with WorkdirLock(_WORKDIR.value):  # not while a training run writes the same workdir
        if _STAGE.value == "descriptor":
            print(_descriptor_report(_WORKDIR.value))
            return
        flips = ({"flip_off": False, "flip_on": True} if _FLIP.value == "both"
                 else {"": FLIPS[_FLIP.value]})
        for sub, flip in flips.items():
            target = None if out is None else Path(out) / sub
            if report:
                print(_report(splits[0], flip, target)["markdown"])
            else:
                print(_predictions(splits, flip, target))


def _scored_config(target: Path, flip: bool | None):
    """The config of the data to score, and ``target`` made (``analysis.rescore``)."""
    from mvkp_jax.analysis import rescore

    workdir = _WORKDIR.value
    config = (load_config(workdir) if _DATA_ROOT.value is None
              else rescore.other_set_config(workdir, _DATA_ROOT.value))
    rescore.new_output(target, workdir, config, data_root=_DATA_ROOT.value,
                       test_time_flip=flip, splits=_SPLITS.value,
                       num_images=_NUM_IMAGES.value, seed=_SEED.value)
    return load_config(target)


def _report(split: str, flip: bool | None, target: Path | None) -> dict:
    from mvkp_jax import evaluation

    if target is None:
        return evaluation.evaluate_workdir(_WORKDIR.value, split=split, test_time_flip=flip)
    config = _scored_config(target, flip)
    with WorkdirLock(target):
        return evaluation.evaluate_workdir(_WORKDIR.value, split=split, test_time_flip=flip,
                                           out=target, config=config)


def _predictions(splits: list[str], flip: bool | None, target: Path) -> str:
    from mvkp_jax import workdir as wd
    from mvkp_jax.analysis import fit_gap
    from mvkp_jax.analysis.split_predictions import predict_splits
    from mvkp_jax.data import sources
    from mvkp_jax.evaluation import estimator_predict_fn
    from mvkp_jax.inference import PoseEstimator

    workdir = _WORKDIR.value
    config = _scored_config(target, flip)
    available = ("train", "val", "test", *sources.extra_split_names(config, target))
    missing = [s for s in splits if s not in available]
    if missing:
        raise app.UsageError(f"--splits: the data has no {', '.join(missing)} (it has "
                             f"{', '.join(available)})")
    estimator = PoseEstimator.from_checkpoint(workdir, test_time_flip=flip)
    try:
        predictions = predict_splits(estimator_predict_fn(estimator),
                                     lambda s: sources.load_split(config, target, s), splits,
                                     sample_size=_NUM_IMAGES.value or None, seed=_SEED.value)
    except ValueError as err:
        raise app.UsageError(f"{workdir}: {err}") from err
    for split, arrays in predictions.items():
        wd.save_predictions(target, split, **arrays)
    return fit_gap.format_table({str(target): fit_gap.summarise(predictions)})


def _descriptor_report(workdir: str) -> str:
    import jax

    from mvkp_jax import descriptor_report
    from mvkp_jax.data.sources import prepare_data
    from mvkp_jax.experiment import restore_model

    config, model, _ = restore_model(workdir, "descriptor")
    metrics = descriptor_report.score_encoder(config, workdir, prepare_data(config, workdir),
                                              jax.jit(lambda images: model(images)))
    return descriptor_report.format_markdown(metrics)


if __name__ == "__main__":
    cli.run(main)
