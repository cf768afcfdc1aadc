"""Evaluate a trained workdir: report.json, report.md and PNG plots in <workdir>/report/.

  python -m experiments.evaluate --workdir=runs/quick [--split=test]
"""

from absl import app, flags

from mvkp_jax import evaluation, runtime

_WORKDIR = flags.DEFINE_string("workdir", None, "A trained experiment's workdir.", required=True)
_SPLIT = flags.DEFINE_string("split", "test", "Split to evaluate on.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    report = evaluation.evaluate_workdir(_WORKDIR.value, split=_SPLIT.value)
    print(report["markdown"])


if __name__ == "__main__":
    app.run(main)
