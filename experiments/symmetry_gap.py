r"""The test splits of trained workdirs scored up to each model's symmetry, per style.

  python -m experiments.symmetry_gap --workdirs=runs/a,runs/b --output=runs/symmetry_gap.md

A backless square stool has four fronts, and a backless bench two: a prediction a quarter
or half turn off is as right as the label there, and the plain geodesic error charges it up
to 180 degrees. This re-scores each workdir's saved test predictions
(``report/<split>_predictions.npz``: in-family ``test``, the shifted ``test_ood`` and
``test_appearance``) against the nearest pose that looks the same (``mvkp_jax.shapes.symmetry``,
``metrics.symmetric_pose_errors_deg``), beside the plain scores and per style, so the
out-of-family gap can be split into the models that are ambiguous and those that are not.
With several workdirs (e.g. the method and the direct baseline, or two ablation variants),
each later one is also compared with the first: its Acc_pi/6 difference per split, plain and
up to symmetry, and the difference of the two models' shifted-split ratios to their
in-family Acc_pi/6 (the generalisation gap), all with 95% bootstrap intervals. A split both
scored on the same images (same angles and models; on the same data, all of them) is paired
on them; a split with other images (another data set, e.g. another generator version whose
held-out split alone is shared) resamples each run's images on its own, and says so.

No model is run and nothing in the workdirs is written. ``--output`` (markdown) and the same
name with ``.json`` (``{"scores": {workdir: ...}, "paired": {"reference": first,
"differences": {workdir: ...}}}``, "paired" with several workdirs only) are written
atomically; existing files are replaced only with ``--overwrite``.
"""

from __future__ import annotations

import sys

from absl import app, flags

from experiments import cli
from experiments.symmetry_plan import (format_paired_table, format_table, paired_differences,
                                       rescore_with_errors)

_WORKDIRS = flags.DEFINE_list("workdirs", None, "Trained and evaluated workdirs on synthetic "
                              "data (method or baseline).", required=True)
_OUTPUT = flags.DEFINE_string("output", "symmetry_gap.md", "Markdown table to write (and .json).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    outputs = cli.table_outputs(_OUTPUT.value, _OVERWRITE.value)
    cli.existing_workdirs(_WORKDIRS.value)
    scores, errors = {}, {}
    reference = _WORKDIRS.value[0]
    for i, workdir in enumerate(_WORKDIRS.value, 1):
        print(f"[{i}/{len(_WORKDIRS.value)}] {workdir}", file=sys.stderr, flush=True)
        try:
            scores[workdir], errors[workdir] = rescore_with_errors(workdir)
        except ValueError as e:
            raise app.UsageError(str(e)) from e
    results, table = {"scores": scores}, format_table(scores)
    if len(scores) > 1:
        try:
            differences = {w: paired_differences(errors[w], errors[reference])
                           for w in list(scores)[1:]}
        except ValueError as e:
            raise app.UsageError(f"{e} ({', '.join(_WORKDIRS.value)})") from e
        results["paired"] = {"reference": reference, "differences": differences}
        table += "\n" + format_paired_table(reference, differences)
    cli.write_table(outputs, results, "Scores up to each model's symmetry", table)


if __name__ == "__main__":
    cli.run(main)
