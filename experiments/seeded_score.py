r"""One setting trained with several seeds, scored together on every test split they share.

  python -m experiments.seeded_score --workdirs=runs/cpu_full_s0,runs/cpu_full_s1 \
      --output=runs/cpu_full_seeds.md

Every run must have scored the same images of a split (one ``data.root``, or each rescored
onto one set with ``experiments.rescore``). Per split: the mean over seeds of MedErr and Acc
at pi/6, pi/8 and pi/12, with two-level 95% bootstrap intervals over seeds and the objects
shown, and each seed's own value. On a synthetic set also per model style, plain and up to
each model's symmetry, and each shifted split's (and style's) Acc_pi/6 as a fraction of the
in-family split's, the out-of-family gap of issue #19, pooled over seeds in the same way
(``experiments.seeded_plan``). With few seeds the seed level of the interval is coarse (two
seeds: each resample draws one of them twice half the time); the per-seed columns show the
spread. Reads the saved predictions (and a synthetic set's annotations) only; writes
``--output`` and its ``.json`` twin atomically (existing files only with ``--overwrite``).
"""

from __future__ import annotations

from absl import app, flags, logging

from experiments import cli
from experiments.seeded_plan import (format_score_style_table, format_score_table, score,
                                     score_by_style)

_WORKDIRS = flags.DEFINE_list("workdirs", None, "Evaluated workdirs of one setting, one per "
                              "seed, all scored on the same images.", required=True)
_OUTPUT = flags.DEFINE_string("output", "seeded_score.md", "Markdown table to write (and "
                              ".json).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    outputs = cli.table_outputs(_OUTPUT.value, _OVERWRITE.value)
    cli.existing_workdirs(_WORKDIRS.value)
    try:
        results = score(_WORKDIRS.value)
        try:
            by_style = score_by_style(_WORKDIRS.value)
        except FileNotFoundError as err:  # the predictions outlived their synthetic set
            logging.warning("no by-style table: %s", err)
            by_style = {}
    except ValueError as err:
        raise app.UsageError(str(err)) from err
    table = format_score_table(results, _WORKDIRS.value)
    if by_style:
        table += "\nBy model style (synthetic sets):\n\n" + format_score_style_table(by_style)
    cli.write_table(outputs, {"workdirs": _WORKDIRS.value, "splits": results,
                              "by_style": by_style},
                    "One setting over seeds", table)


if __name__ == "__main__":
    cli.run(main)
