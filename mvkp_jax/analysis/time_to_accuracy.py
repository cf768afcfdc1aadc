r"""Validation accuracy against wall time, for recipes that split their time differently.

  python -m mvkp_jax.analysis.time_to_accuracy --workdirs=runs/a,runs/b --labels=old,new \
      --output=docs/experiments/time_to_accuracy.png

Each workdir's clock starts at its first logged training row (stage 1's first step: data
generation is not counted) and each point is a stage-2 validation score (``val_acc_pi_6``
in ``metrics.jsonl``) at the wall time it was logged, so a recipe that trains stage 1 longer
pays for it on the x axis. Runs measured on one machine under the same load compare; the
times of runs on a loaded machine are longer than on a quiet one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from absl import app, flags

from mvkp_jax.train.writer import read_metrics

STAGE = "pose"


def accuracy_curve(workdir: str | Path, stage: str = STAGE) -> tuple[np.ndarray, np.ndarray]:
    """(minutes since the first logged row, validation Acc_pi/6) of ``stage``'s evaluations.

    Raises:
      ValueError: the workdir logged no row with a time, or no evaluation of ``stage``.
    """
    rows = [r for r in read_metrics(workdir) if "time" in r]
    if not rows:
        raise ValueError(f"{workdir}: metrics.jsonl holds no timed rows")
    start = min(float(r["time"]) for r in rows)
    evals = [r for r in rows if r.get("stage") == stage and "val_acc_pi_6" in r]
    if not evals:
        raise ValueError(f"{workdir}: no {stage} evaluation (val_acc_pi_6) was logged")
    minutes = np.array([(float(r["time"]) - start) / 60.0 for r in evals])
    return minutes, np.array([float(r["val_acc_pi_6"]) for r in evals])


def plot(workdirs: Sequence[str | Path], labels: Sequence[str], path: str | Path) -> Path:
    """One line per workdir (``accuracy_curve``), labelled, saved as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mvkp_jax.plots import _save

    if len(workdirs) != len(labels):
        raise ValueError(f"{len(workdirs)} workdirs but {len(labels)} labels")
    fig, ax = plt.subplots(figsize=(5.6, 3.6))
    for workdir, label in zip(workdirs, labels):
        minutes, acc = accuracy_curve(workdir)
        ax.plot(minutes, acc, marker="o", lw=1.4, label=label)
    ax.set(xlabel="wall time from stage 1's first step (minutes)",
           ylabel="validation Acc_pi/6", title="Time to accuracy", ylim=(0, 1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _define_flags() -> dict[str, flags.FlagHolder]:
    # Defined only when run as a program: importing this module (an analysis library) must
    # not claim flag names that other programs define.
    return {"workdirs": flags.DEFINE_list("workdirs", None, "Trained workdirs."),
            "labels": flags.DEFINE_list("labels", None,
                                        "One label per workdir (default: the folder names)."),
            "output": flags.DEFINE_string("output", "time_to_accuracy.png",
                                          "PNG to write (not replaced).")}


def main(argv, f: dict[str, flags.FlagHolder]):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if not f["workdirs"].value:
        raise app.UsageError("--workdirs is required")
    labels = f["labels"].value or [Path(w).name for w in f["workdirs"].value]
    if Path(f["output"].value).exists():
        raise app.UsageError(f"{f['output'].value} exists: give another --output")
    try:
        print(plot(f["workdirs"].value, labels, f["output"].value))
    except ValueError as err:
        raise app.UsageError(str(err)) from err


if __name__ == "__main__":
    _flags = _define_flags()
    app.run(lambda argv: main(argv, _flags))
