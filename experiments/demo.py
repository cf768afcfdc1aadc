"""`make demo`: the quick end-to-end experiment on the embedded chair data.

Renders the chair template's m views and random views with projected keypoints, generates a
small real-like chair set (contact sheet), trains stage 1 and stage 2 with the ``quick``
config, evaluates on held-out instances and prints the headline numbers and the report path.

  python -m experiments.demo --workdir=runs/demo
"""

from pathlib import Path

import numpy as np
from absl import app, flags

from mvkp_jax import descriptor_report, pipeline, plots, runtime
from mvkp_jax.analysis.headline import headline
from mvkp_jax.configs import quick
from mvkp_jax.data.sources import load_split, prepare_data

_WORKDIR = flags.DEFINE_string("workdir", "runs/demo", "Where the demo writes everything.")


def contact_sheets(config, workdir: Path) -> list[Path]:
    """Template views, random template renders and real-like training images, keypoints on."""
    data = prepare_data(config, workdir)
    out = workdir / "report"
    views, pool = data.template_views, data.template_pool
    train = data.train.batch(np.arange(min(24, len(data.train))))
    sheets = [
        plots.image_grid(list(views["image"]), out / "template_views.png",
                         points=list(views["keypoints"]), visible=list(views["keypoint_visible"]),
                         titles=[f"view {a:.0f},{e:.0f},{t:.0f}" for a, e, t in views["angles"]],
                         suptitle="the m fixed template views (sparse keypoints)"),
        plots.image_grid(list(pool["image"][:16]), out / "template_random_views.png",
                         points=list(pool["dense_keypoints"][:16]),
                         visible=list(pool["dense_visible"][:16]),
                         suptitle="random template renders (dense skeleton points)"),
        plots.image_grid(list(train["image"]), out / "train_images.png",
                         points=list(train["keypoints"]), visible=list(train["keypoint_visible"]),
                         suptitle="real-like training images (held-out instances are never "
                                  "shown in training)"),
    ]
    return sheets


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    workdir = Path(_WORKDIR.value).resolve()
    config = quick.get_config()
    sheets = contact_sheets(config, workdir)
    # Stage 1 alone first, so its descriptor report (PCK, keypoint identity, maps) is written;
    # the full run then resumes the finished stage 1 and trains stage 2.
    descriptors = pipeline.train_and_evaluate(config, workdir, stages="descriptor")
    report = pipeline.train_and_evaluate(config, workdir)
    print("\n" + report["markdown"])
    print(headline(config.category, report, descriptors,
                   load_split(config, workdir, "test")["angles"]))
    print(f"report: {workdir / 'report' / 'report.md'}; stage 1: "
          f"{workdir / descriptor_report.REPORT_DIR / 'report.md'}")
    print("pictures: " + ", ".join(str(p) for p in sheets + [workdir / p for p in
                                                            report["plots"]]))


if __name__ == "__main__":
    app.run(main)
