r"""Score a trained workdir's model on another synthetic set's test splits.

  python -m experiments.rescore --workdir=runs/b --data_root=runs/a/data/chair \
      --out=runs/b_on_a
  python -m experiments.symmetry_gap --workdirs=runs/a,runs/b_on_a   # paired on a's images

Two models trained on different data sets (another generator setting, other views per
instance, another seed) are otherwise scored on different test images, which only an
unpaired comparison can use. This writes a new workdir ``--out`` holding ``--workdir``'s
checkpoints, templates and config with ``data.root`` set to ``--data_root`` (and
``rescored_from.json`` naming both), then evaluates it there: its ``report/`` scores every
test split of the other set, calibrated on that set's val split. ``--workdir`` is only read.
``--out`` must not exist; it is built in a temporary folder beside it and renamed when
complete.

The other set must be a complete synthetic set of the same category and image size. Its
test instances must be unseen by the model: a set made with another ``--config.seed`` draws
every instance afresh, but one made with the same seed and other views per instance reuses
instance parameters across splits (``synthetic.instance_params``), so this refuses a set
made with the training set's seed.
"""

from __future__ import annotations

from absl import app, flags

from experiments import cli
from experiments.rescore_plan import make_rescore_workdir
from mvkp_jax import runtime
from mvkp_jax.workdir_lock import WorkdirLock

_WORKDIR = flags.DEFINE_string("workdir", None, "A trained experiment's workdir (read only).",
                               required=True)
_DATA_ROOT = flags.DEFINE_string("data_root", None, "A complete synthetic set (the folder "
                                 "with meta.json and annotations.npz).", required=True)
_OUT = flags.DEFINE_string("out", None, "The new workdir to write (must not exist).",
                           required=True)
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    cli.existing_workdirs([_WORKDIR.value])
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    from mvkp_jax import evaluation

    with WorkdirLock(_WORKDIR.value):  # not while a training run writes its checkpoints
        out = make_rescore_workdir(_WORKDIR.value, _DATA_ROOT.value, _OUT.value)
    with WorkdirLock(out):
        result = evaluation.evaluate_workdir(out)
    print(result["markdown"])


if __name__ == "__main__":
    cli.run(main)
