r"""One self-contained HTML page comparing finished runs.

  python -m experiments.report --workdirs=runs/quick,runs/q5 --output=compare.html

For each workdir: the final tables with 95% bootstrap intervals (report/report.json), the
configs side by side with the differing fields highlighted, the curves of every metric in
metrics.jsonl, the Acc-theta curves overlaid and the report pictures side by side. Images are
embedded, so the one file can be mailed or archived. The page is written atomically; an
existing --output is replaced only with --overwrite.
"""

import sys

from absl import app, flags

from mvkp_jax import compare

_WORKDIRS = flags.DEFINE_list("workdirs", None, "Comma-separated workdirs to compare.",
                              required=True)
_OUTPUT = flags.DEFINE_string("output", "compare.html", "The HTML file to write.")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace an existing --output file.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    try:
        path = compare.write_page(_WORKDIRS.value, _OUTPUT.value, overwrite=_OVERWRITE.value)
    except (compare.CompareError, OSError) as err:
        print(f"report: error: {err}", file=sys.stderr)
        sys.exit(2)
    print(f"wrote {path}")


if __name__ == "__main__":
    app.run(main)
