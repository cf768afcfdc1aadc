r"""What the test-time flip changes, per trained workdir: paired differences on its test splits.

  python -m experiments.flip_gain --workdirs=runs/a,runs/b --output=runs/flip_gain.md

Each workdir's model predicts every image of its test splits (in-family ``test`` and, where
the data has them, ``test_ood`` and ``test_appearance``) once without and once with
``mvkp_jax.test_time_flip``; nothing in the workdir is written. The table gives MedErr and
Acc_pi/6 of both, the paired-bootstrap difference (flip minus plain, 95%), and the selective
gain: Acc_pi/6 of the 50% with the highest raw confidence minus Acc_pi/6 of all (issue #14's
confidence target; calibration is monotone, so the raw score ranks as the calibrated one).
``--output`` (markdown) and the same name with ``.json`` are written atomically; existing files
are replaced only with ``--overwrite``.
"""

from __future__ import annotations

import sys

from absl import app, flags

from experiments import cli
from experiments.flip_plan import compare_workdir, format_table
from mvkp_jax import runtime
from mvkp_jax.workdir_lock import WorkdirLock

_WORKDIRS = flags.DEFINE_list("workdirs", None, "Trained workdirs (method or baseline).",
                              required=True)
_OUTPUT = flags.DEFINE_string("output", "flip_gain.md", "Markdown table to write (and .json).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    outputs = cli.table_outputs(_OUTPUT.value, _OVERWRITE.value)
    cli.existing_workdirs(_WORKDIRS.value)
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    results = {}
    for i, workdir in enumerate(_WORKDIRS.value, 1):
        print(f"[{i}/{len(_WORKDIRS.value)}] {workdir}", file=sys.stderr, flush=True)
        with WorkdirLock(workdir):  # not while a training run writes it
            results[workdir] = compare_workdir(workdir)
    cli.write_table(outputs, results, "Test-time flip: paired differences",
                    format_table(results))


if __name__ == "__main__":
    cli.run(main)
