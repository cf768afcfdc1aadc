r"""Compare two settings trained with several seeds on every test split they share.

  python -m experiments.seeded_compare --reference=runs/control_s0,runs/control_s1 \
      --variant=runs/warmup_s0,runs/warmup_s1 --output=runs/warmup_vs_control.md

Run s of ``--variant`` is paired with run s of ``--reference`` (e.g. the two share stage 1),
and all runs must have scored the same images (one ``data.root``). Per split (``test`` and,
where scored, ``test_ood`` and ``test_appearance``): each setting's mean Acc_pi/6 over seeds
and the mean paired difference, with a two-level 95% bootstrap interval over seeds and the
objects shown (``experiments.seeded_plan``); on a synthetic set also per model style,
plain and up to each model's symmetry. Reads the saved predictions (and a synthetic set's
annotations) only; writes ``--output`` and its ``.json`` twin atomically (existing files
only with ``--overwrite``).

``--stage=descriptor`` compares stage-1 runs instead, from their descriptor reports: PCK and
keypoint identity per split, and on each shifted split its ratio to in-family
(``experiments.descriptor_seeded_plan``).
"""

from __future__ import annotations

from absl import app, flags, logging

from experiments import cli, descriptor_seeded_plan
from experiments.seeded_plan import compare, compare_by_style, format_style_table, format_table

_REFERENCE = flags.DEFINE_list("reference", None, "Evaluated workdirs of the reference "
                               "setting, one per seed.", required=True)
_VARIANT = flags.DEFINE_list("variant", None, "Evaluated workdirs of the variant, in the "
                             "reference's seed order.", required=True)
_OUTPUT = flags.DEFINE_string("output", "seeded_compare.md", "Markdown table to write (and "
                              ".json).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
_STAGE = flags.DEFINE_enum("stage", "pose", ["pose", "descriptor"], "pose: Acc_pi/6 from the "
                           "saved predictions; descriptor: the stage-1 reports' PCK.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    outputs = cli.table_outputs(_OUTPUT.value, _OVERWRITE.value)
    cli.existing_workdirs([*_REFERENCE.value, *_VARIANT.value])
    if _STAGE.value == "descriptor":
        _compare_descriptors(outputs)
        return
    try:
        results = compare(_REFERENCE.value, _VARIANT.value)
        try:
            by_style = compare_by_style(_REFERENCE.value, _VARIANT.value)
        except FileNotFoundError as err:  # the predictions outlived their synthetic set
            logging.warning("no by-style table: %s", err)
            by_style = {}
    except ValueError as err:
        raise app.UsageError(str(err)) from err
    table = format_table(results, _REFERENCE.value, _VARIANT.value)
    if by_style:
        table += "\nBy model style (synthetic sets):\n\n" + format_style_table(by_style)
    cli.write_table(outputs, {"reference": _REFERENCE.value, "variant": _VARIANT.value,
                              "splits": results, "by_style": by_style},
                    "Seeded comparison: variant minus reference", table)


def _compare_descriptors(outputs) -> None:
    plan = descriptor_seeded_plan
    try:
        results = plan.compare(_REFERENCE.value, _VARIANT.value)
        try:
            by_style = plan.compare_by_style(_REFERENCE.value, _VARIANT.value)
        except FileNotFoundError as err:  # the reports outlived their synthetic set
            logging.warning("no by-style table: %s", err)
            by_style = {}
    except (ValueError, FileNotFoundError) as err:
        raise app.UsageError(str(err)) from err
    table = plan.format_table(results, _REFERENCE.value, _VARIANT.value)
    if by_style:
        table += "\nBy model style (synthetic sets):\n\n" + plan.format_style_table(by_style)
    cli.write_table(outputs, {"reference": _REFERENCE.value, "variant": _VARIANT.value,
                              "stage": "descriptor", "splits": results, "by_style": by_style},
                    "Seeded stage-1 comparison: variant minus reference", table)


if __name__ == "__main__":
    cli.run(main)
