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
from pathlib import Path

from absl import app, flags

from experiments import cli
from experiments.flip_plan import compare_workdir, format_table
from mvkp_jax import atomic, runtime
from mvkp_jax.workdir import load_config
from mvkp_jax.workdir_lock import WorkdirLock

_WORKDIRS = flags.DEFINE_list("workdirs", None, "Trained workdirs (method or baseline).",
                              required=True)
_OUTPUT = flags.DEFINE_string("output", "flip_gain.md", "Markdown table to write (and .json).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    output = Path(_OUTPUT.value)
    outputs = (output, output.with_suffix(".json"))
    if output.suffix != ".md":
        raise app.UsageError(f"--output must end in .md; got {output}")
    if not _OVERWRITE.value and any(p.exists() for p in outputs):
        raise app.UsageError(f"{' or '.join(map(str, outputs))} exists (--overwrite replaces it)")
    for workdir in _WORKDIRS.value:
        if not Path(workdir).is_dir():
            raise app.UsageError(f"--workdirs: {workdir} is not a directory")
        load_config(workdir)  # a workdir at all? (before the lock file is written there)
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    results = {}
    for i, workdir in enumerate(_WORKDIRS.value, 1):
        print(f"[{i}/{len(_WORKDIRS.value)}] {workdir}", file=sys.stderr, flush=True)
        with WorkdirLock(workdir):  # not while a training run writes it
            results[workdir] = compare_workdir(workdir)
    table = format_table(results)
    output.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_json(outputs[1], results, indent=2)
    atomic.write_text(output, "# Test-time flip: paired differences\n\n" + table)
    print(table)


if __name__ == "__main__":
    cli.run(main)
