r"""Tables and pages from finished workdirs and saved predictions; no model is run.

  python -m experiments.analyze seeds --workdirs=runs/cpu_full_s0,runs/cpu_full_s1 \
      --output=runs/cpu_full_seeds.md
  python -m experiments.analyze seeds --reference=runs/control_s0,runs/control_s1 \
      --variant=runs/warmup_s0,runs/warmup_s1 --output=runs/warmup_vs_control.md
  python -m experiments.analyze symmetry --workdirs=runs/a,runs/b --output=runs/symmetry.md
  python -m experiments.analyze paired --reference=runs/q_flip/flip_off \
      --variant=runs/q_flip/flip_on --names=plain,flip --output=runs/flip_gain.md
  python -m experiments.analyze fit --workdirs=runs/cpu_full_s0_fit --output=runs/fit.md
  python -m experiments.analyze html --workdirs=runs/quick,runs/q5 --output=compare.html

Sub-commands (the first argument):

seeds: one setting trained with several seeds (``--workdirs``), or two (``--reference`` and
``--variant``, run s of each paired, e.g. sharing stage 1), scored on every test split all
runs scored (one ``data.root``, or each evaluated onto one set with ``evaluate --data_root``).
Per split the mean over seeds of MedErr and Acc (one setting) or of the paired difference
(two), with two-level 95% bootstrap intervals over seeds and the objects shown, and each
seed's own value; on a synthetic set also per model style, plain and up to each model's
symmetry, with each shifted split's Acc_pi/6 as a fraction of the in-family split's
(``mvkp_jax.analysis.seeded``). ``--stage=descriptor`` compares two stage-1 settings from
their descriptor reports instead: PCK and keypoint identity per split, and each shifted
split's ratio to in-family (``mvkp_jax.analysis.descriptor_seeded``).

symmetry: the saved test predictions of ``--workdirs`` scored against the nearest pose that
looks the same (``mvkp_jax.shapes.symmetry``) beside the plain scores, per split and style;
each later workdir is compared with the first (paired on the same images, else each run's
images resampled on its own), including the difference of their shifted-split ratios to
in-family (``mvkp_jax.analysis.symmetry``).

paired: two scorings of the same images, ``--reference`` and ``--variant`` (one folder each,
e.g. ``evaluate --test_time_flip=both``'s flip_off and flip_on): per split both MedErr and
Acc_pi/6, the paired-bootstrap difference (variant minus reference, 95%, objects resampled
where known) and the selective gain, Acc_pi/6 of the 50% with the highest raw confidence
minus Acc_pi/6 of all (``mvkp_jax.analysis.flip``).

fit: per workdir (folders of ``evaluate --splits=train,val,test``) and split of ``--splits``
(the last the reference of the others): Acc_pi/6 and MedErr with 95% intervals over the
objects, each split's Acc_pi/6 minus the last's and the error modes
(``metrics.azimuth_error_modes``); a model that misses on its own training images is short
of capacity or steps (``mvkp_jax.analysis.fit_gap``).

html: one self-contained page comparing finished runs (``mvkp_jax.compare``): the final tables
with 95% intervals, the configs side by side with the differing fields highlighted, the
curves of metrics.jsonl, the Acc-theta curves overlaid and the report pictures, embedded.

Nothing in the workdirs is written. ``--output`` (markdown, and the same name with ``.json``;
html: the page) is written atomically; existing files are replaced only with ``--overwrite``.
"""

from __future__ import annotations

import sys

from absl import app, flags, logging

from mvkp_jax import cli

COMMANDS = ("seeds", "symmetry", "paired", "fit", "html")

_WORKDIRS = flags.DEFINE_list("workdirs", None, "seeds (one setting, a run per seed), "
                              "symmetry, fit, html: evaluated workdirs or evaluate --out "
                              "folders.")
_REFERENCE = flags.DEFINE_list("reference", None, "seeds: the reference setting's runs, one "
                               "per seed; paired: the one reference folder.")
_VARIANT = flags.DEFINE_list("variant", None, "seeds: the variant's runs, in the reference's "
                             "seed order; paired: the one variant folder.")
_STAGE = flags.DEFINE_enum("stage", "pose", ["pose", "descriptor"], "seeds: pose: Acc_pi/6 "
                           "from the saved predictions; descriptor: the stage-1 reports' PCK.")
_SPLITS = flags.DEFINE_list("splits", ["train", "val", "test"], "fit: the saved splits of "
                            "each workdir to tabulate; the last is the reference of the others.")
_NAMES = flags.DEFINE_list("names", ["reference", "variant"], "paired: the two columns' names.")
_OUTPUT = flags.DEFINE_string("output", None, "The markdown table (and .json) to write; html: "
                              "the page. Default: <sub-command>.md, compare.html.")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) != 2 or argv[1] not in COMMANDS:
        raise app.UsageError(f"give one sub-command of {', '.join(COMMANDS)}; got "
                             f"{' '.join(argv[1:]) or 'none'}")
    command = argv[1]
    if command == "html":
        return _html()
    output = _OUTPUT.value or f"{command}.md"
    outputs = cli.table_outputs(output, _OVERWRITE.value)
    {"seeds": _seeds, "symmetry": _symmetry, "paired": _paired, "fit": _fit}[command](outputs)


def _need(*names: str) -> None:
    """Refuse a sub-command without its flags ``names`` (``app.UsageError``)."""
    given = {"workdirs": _WORKDIRS.value, "reference": _REFERENCE.value,
             "variant": _VARIANT.value}
    missing = [n for n in names if not given[n]]
    if missing:
        raise app.UsageError(f"this sub-command needs --{', --'.join(missing)}")


def _seeds(outputs) -> None:
    if _WORKDIRS.value and not (_REFERENCE.value or _VARIANT.value):
        if _STAGE.value == "descriptor":
            raise app.UsageError("--stage=descriptor compares two settings: give --reference "
                                 "and --variant")
        return _score_seeds(outputs)
    _need("reference", "variant")
    cli.existing_workdirs([*_REFERENCE.value, *_VARIANT.value])
    if _STAGE.value == "descriptor":
        from mvkp_jax.analysis import descriptor_seeded as plan
        title, extra = "Seeded stage-1 comparison: variant minus reference", {
            "stage": "descriptor"}
    else:
        from mvkp_jax.analysis import seeded as plan
        title, extra = "Seeded comparison: variant minus reference", {}
    try:
        results = plan.compare(_REFERENCE.value, _VARIANT.value)
        try:
            by_style = plan.compare_by_style(_REFERENCE.value, _VARIANT.value)
        except FileNotFoundError as err:  # the predictions outlived their synthetic set
            logging.warning("no by-style table: %s", err)
            by_style = {}
    except (ValueError, FileNotFoundError) as err:
        raise app.UsageError(str(err)) from err
    table = plan.format_table(results, _REFERENCE.value, _VARIANT.value)
    if by_style:
        table += "\nBy model style (synthetic sets):\n\n" + plan.format_style_table(by_style)
    cli.write_table(outputs, {"reference": _REFERENCE.value, "variant": _VARIANT.value,
                              **extra, "splits": results, "by_style": by_style}, title, table)


def _score_seeds(outputs) -> None:
    from mvkp_jax.analysis import seeded

    cli.existing_workdirs(_WORKDIRS.value)
    try:
        results = seeded.score(_WORKDIRS.value)
        try:
            by_style = seeded.score_by_style(_WORKDIRS.value)
        except FileNotFoundError as err:  # the predictions outlived their synthetic set
            logging.warning("no by-style table: %s", err)
            by_style = {}
    except ValueError as err:
        raise app.UsageError(str(err)) from err
    table = seeded.format_score_table(results, _WORKDIRS.value)
    if by_style:
        table += ("\nBy model style (synthetic sets):\n\n"
                  + seeded.format_score_style_table(by_style))
    cli.write_table(outputs, {"workdirs": _WORKDIRS.value, "splits": results,
                              "by_style": by_style}, "One setting over seeds", table)


def _symmetry(outputs) -> None:
    from mvkp_jax.analysis import symmetry

    _need("workdirs")
    workdirs = _WORKDIRS.value
    cli.existing_workdirs(workdirs)
    scores, errors = {}, {}
    for i, workdir in enumerate(workdirs, 1):
        print(f"[{i}/{len(workdirs)}] {workdir}", file=sys.stderr, flush=True)
        try:
            scores[workdir], errors[workdir] = symmetry.rescore_with_errors(workdir)
        except ValueError as e:
            raise app.UsageError(str(e)) from e
    results, table = {"scores": scores}, symmetry.format_table(scores)
    if len(scores) > 1:
        reference = workdirs[0]
        try:
            differences = {w: symmetry.paired_differences(errors[w], errors[reference])
                           for w in list(scores)[1:]}
        except ValueError as e:
            raise app.UsageError(f"{e} ({', '.join(workdirs)})") from e
        results["paired"] = {"reference": reference, "differences": differences}
        table += "\n" + symmetry.format_paired_table(reference, differences)
    cli.write_table(outputs, results, "Scores up to each model's symmetry", table)


def _paired(outputs) -> None:
    from mvkp_jax.analysis import flip, seeded
    from mvkp_jax.workdir import load_predictions

    _need("reference", "variant")
    if len(_REFERENCE.value) != 1 or len(_VARIANT.value) != 1 or len(_NAMES.value) != 2:
        raise app.UsageError("paired takes one --reference, one --variant and two --names")
    reference, variant = _REFERENCE.value[0], _VARIANT.value[0]
    cli.existing_workdirs([reference, variant])
    splits = seeded.shared_splits([reference, variant])
    if not splits:
        raise app.UsageError("no test split was scored by both: evaluate them first")
    names = tuple(_NAMES.value)
    try:
        rows = flip.compare_predictions({s: load_predictions(reference, s) for s in splits},
                                        {s: load_predictions(variant, s) for s in splits},
                                        names=names)
    except (ValueError, KeyError) as err:
        raise app.UsageError(f"{reference}, {variant}: {cli.one_line(err)}") from err
    cli.write_table(outputs, {"reference": reference, "variant": variant, "names": names,
                              "splits": rows},
                    f"{names[1]} minus {names[0]}: paired differences",
                    flip.format_table({variant: rows}, names=names))


def _fit(outputs) -> None:
    from mvkp_jax.analysis import fit_gap
    from mvkp_jax.data.synthetic_format import ALL_SPLITS
    from mvkp_jax.workdir import load_predictions

    splits = _SPLITS.value
    if (not splits or len(set(splits)) < len(splits)
            or any(s not in ALL_SPLITS for s in splits)):
        raise app.UsageError(f"--splits must name distinct splits of {ALL_SPLITS}; got "
                             f"{splits}")
    _need("workdirs")
    cli.existing_workdirs(_WORKDIRS.value)
    results = {}
    for workdir in _WORKDIRS.value:
        try:
            results[workdir] = fit_gap.summarise({s: load_predictions(workdir, s)
                                                  for s in splits})
        except FileNotFoundError as err:
            raise app.UsageError(f"{workdir}: {cli.one_line(err)}") from err
    cli.write_table(outputs, {"splits": splits, "results": results},
                    "Fit to the training images against held-out ones",
                    fit_gap.format_table(results))


def _html() -> None:
    from mvkp_jax import compare

    _need("workdirs")
    try:
        path = compare.write_page(_WORKDIRS.value, _OUTPUT.value or "compare.html",
                                  overwrite=_OVERWRITE.value)
    except compare.CompareError as err:
        raise app.UsageError(str(err)) from err
    print(f"wrote {path}")


if __name__ == "__main__":
    cli.run(main)
