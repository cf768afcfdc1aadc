"""Evaluate a trained workdir: report.json, report.md and PNG plots in <workdir>/report/.

  python -m experiments.evaluate --workdir=runs/quick [--split=test]
  python -m experiments.evaluate --workdir=runs/quick --stage=descriptor
  python -m experiments.evaluate --workdir=runs/quick --notest_time_flip

``--stage=descriptor`` scores the trained stage-1 encoder again on the test split and rewrites
<workdir>/descriptor_report/ (PCK, keypoint and part identity, view distinctness, the
azimuth-gap tables and limits.png): for a run made before the report gained a measurement.
A synthetic set's shifted splits (held-out styles, held-out appearance) are scored with it:
their PCK and keypoint identity, and each one's ratio to the in-family test split.

User errors (no such workdir, an unfinished or corrupt one) end as one line and exit status 2.
"""

from pathlib import Path

from absl import app, flags

from experiments import cli
from mvkp_jax import evaluation, runtime
from mvkp_jax.workdir import load_config
from mvkp_jax.workdir_lock import WorkdirLock

_WORKDIR = flags.DEFINE_string("workdir", None, "A trained experiment's workdir.", required=True)
_SPLIT = flags.DEFINE_enum("split", "test", ["train", "val", "test"], "Split to evaluate on.")
_STAGE = flags.DEFINE_enum("stage", "pose", ["pose", "descriptor"],
                           "pose: the finished model's pose report; descriptor: the stage-1 "
                           "descriptor report (test split, and each shifted split against it).")
_FLIP = flags.DEFINE_bool("test_time_flip", None,
                          "Predict from each image and its left-right mirror "
                          "(mvkp_jax.test_time_flip); unset: the workdir config's "
                          "pose.test_time_flip. Refits the calibration to match.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if not Path(_WORKDIR.value).is_dir():
        raise app.UsageError(f"--workdir={_WORKDIR.value} is not a directory")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    load_config(_WORKDIR.value)  # a workdir at all? (before the lock file is written there)
    with WorkdirLock(_WORKDIR.value):  # not while a training run writes the same workdir
        if _STAGE.value == "descriptor":
            if _SPLIT.value != "test":
                raise app.UsageError("--stage=descriptor scores the test split and every "
                                     "shifted split together (its report's 'By test "
                                     "split'): leave --split out")
            print(_descriptor_report(_WORKDIR.value))
            return
        report = evaluation.evaluate_workdir(_WORKDIR.value, split=_SPLIT.value,
                                             test_time_flip=_FLIP.value)
    print(report["markdown"])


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
