r"""Train (and evaluate) one experiment.

  python -m experiments.train --config=quick --workdir=runs/quick
  python -m experiments.train --config=experiments/configs/quick.py --workdir=runs/q5 \
      --config.model.num_views=5
  python -m experiments.train --config=experiments/configs/cpu_full.py --workdir=runs/s1 \
      --stages=descriptor   # stage 1 alone, with its descriptor report

Re-running the same command resumes from the last checkpoint of the unfinished stage; a
config that differs from the workdir's (other than the fields ``config_checks`` documents
as safe, e.g. larger step counts) is refused before anything is written. User errors end
as one line and exit status 2 (``--verbose``: with the traceback).
"""

from pathlib import Path

from absl import app, flags

from mvkp_jax import cli, distributed, pipeline, runtime
from mvkp_jax import workdir as wd
from mvkp_jax.train import sharding

_CONFIG = cli.define_config_file("config", "default",
                                 "Experiment config: a file, or a shipped config's name "
                                 "(mvkp_jax.configs.NAMES).", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for data, checkpoints and reports.",
                               required=True)
_EVALUATE = flags.DEFINE_bool("evaluate", True, "Evaluate on the test split after training.")
_STAGES = flags.DEFINE_enum("stages", "all", pipeline.STAGE_CHOICES,
                            "'descriptor': stage 1 only, with its descriptor report; "
                            "'all': every stage of config.method.")
distributed.define_flags()
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    distributed.initialize_from_flags()
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    pipeline.train_and_evaluate(_CONFIG.value, _WORKDIR.value, evaluate=_EVALUATE.value,
                                stages=_STAGES.value)
    if sharding.is_primary():
        _print_outputs(Path(_WORKDIR.value), stages=_STAGES.value)


def _print_outputs(workdir: Path, *, stages: str) -> None:
    """Where the report and the checkpoints of the finished run are."""
    report_dir = wd.descriptor_report_dir if stages == "descriptor" else wd.report_dir
    report = report_dir(workdir) / "report.md"
    if report.exists():
        print(f"report: {report}")
    for checkpoint in sorted(p for p in wd.checkpoints_dir(workdir).glob("*") if p.is_dir()):
        print(f"checkpoint: {checkpoint}")


if __name__ == "__main__":
    cli.run(main)
