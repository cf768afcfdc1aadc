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
from typing import Any

import numpy as np
from absl import app, flags

from experiments import cli
from mvkp_jax import atomic, bootstrap, runtime, scoring
from mvkp_jax.data import sources
from mvkp_jax.evaluation import EVAL_BATCH
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.workdir import load_config
from mvkp_jax.workdir_lock import WorkdirLock

_WORKDIRS = flags.DEFINE_list("workdirs", None, "Trained workdirs (method or baseline).",
                              required=True)
_OUTPUT = flags.DEFINE_string("output", "flip_gain.md", "Markdown table to write (and .json).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing output files.")
flags.adopt_module_key_flags(cli)  # --verbose in --help

SELECTIVE_FRACTION = 0.5


def selective_gain(errors_deg: np.ndarray, score: np.ndarray,
                   fraction: float = SELECTIVE_FRACTION) -> float:
    """Acc_pi/6 of the ``fraction`` of images with the highest ``score`` minus Acc_pi/6 of
    all: errors_deg, score (N,)."""
    correct = np.asarray(errors_deg) < 30.0
    keep = max(1, int(round(fraction * correct.size)))
    top = np.argsort(-np.asarray(score), kind="stable")[:keep]
    return float(correct[top].mean() - correct.mean())


def score_split(estimator: PoseEstimator, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-image geodesic errors (N,) and raw confidences (N,) of one split."""
    def predict(images):
        out = estimator.predict(images, batch_size=EVAL_BATCH)
        return {"angles": np.stack([out["azimuth"], out["elevation"], out["tilt"]], -1),
                "raw": out["raw_confidence"]}

    predictions, _ = scoring.evaluate(predict, arrays)
    return {"errors": predictions["error_deg"], "raw": predictions["raw"]}


def compare_workdir(workdir: str) -> dict[str, dict[str, Any]]:
    """{split: {"n", "plain", "flip" (MedErr, Acc_pi/6, selective gain), "difference"}}."""
    config = load_config(workdir)
    splits = ["test", *sources.extra_split_names(config, workdir)]
    arrays = {s: sources.load_split(config, workdir, s) for s in splits}
    scored = {}
    for flip in (False, True):
        est = PoseEstimator.from_checkpoint(workdir, test_time_flip=flip)
        scored[flip] = {s: score_split(est, a) for s, a in arrays.items() if len(a["image"])}
    rows = {}
    for split, plain in scored[False].items():
        flipped = scored[True][split]
        diff = bootstrap.paired_difference(flipped["errors"], plain["errors"])
        rows[split] = {
            "n": int(plain["errors"].size),
            **{name: {"med_err": float(np.median(s["errors"])),
                      "acc_pi_6": float(np.mean(s["errors"] < 30.0)),
                      "selective_gain": selective_gain(s["errors"], s["raw"])}
               for name, s in (("plain", plain), ("flip", flipped))},
            "difference": {k: diff[k] for k in ("med_err", "acc_pi_6")},
        }
    return rows


def format_table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    lines = ["| workdir | split | n | MedErr plain -> flip | Acc_pi/6 plain -> flip | "
             "Acc_pi/6 flip minus plain [95%] | selective gain plain -> flip |",
             "|---|---|---:|---|---|---|---|"]
    for workdir, rows in results.items():
        for split, r in rows.items():
            d = r["difference"]["acc_pi_6"]
            lines.append(
                f"| {Path(workdir).name} | {split} | {r['n']} | {r['plain']['med_err']:.1f} -> "
                f"{r['flip']['med_err']:.1f} | {r['plain']['acc_pi_6']:.3f} -> "
                f"{r['flip']['acc_pi_6']:.3f} | {d['difference']:+.3f} [{d['low']:+.3f}, "
                f"{d['high']:+.3f}] | {r['plain']['selective_gain']:+.3f} -> "
                f"{r['flip']['selective_gain']:+.3f} |")
    return "\n".join(lines) + "\n"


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
