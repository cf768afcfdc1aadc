r"""Generate the embedded real-like image set of one class (format: ``mvkp_jax.data.synthetic``).

  python -m experiments.make_data --category=chair --num_images=5000 --image_size=224 \
      --out=data/chair [--seed=0] [--backgrounds_dir=photos/] [--views_per_instance=8] \
      [--workers=2] [--split_fractions=0.6,0.08,0.2,0.06,0.06] [--nohold_out_styles] \
      [--test_views_per_instance=1]

``--split_fractions`` are the instance fractions of (train, val, test[, test_ood[,
test_appearance]]), summing to 1; e.g. a scoring set for ``experiments.evaluate
--data_root`` with many held-out-style chairs: ``--views_per_instance=1
--split_fractions=0.05,0.15,0.3,0.5``
(docs/experiments/2026-12-24-full-style-coverage.md).
``--nohold_out_styles`` draws every split from every style (then no test_ood fraction).
``--test_views_per_instance=1`` renders one view of each object of the scored splits
(test, test_ood, test_appearance) and keeps ``--views_per_instance`` for train and val; the
fractions are then of the images.

Re-running with the same arguments resumes an interrupted run; other arguments need
``--overwrite``, which deletes only the files this tool wrote. ``--out`` must be a new or
empty folder, or one this tool made (its meta.json): any other folder is refused untouched.
User errors end as one line and exit status 2 (``--verbose``: with the traceback).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path

from absl import app, flags

from mvkp_jax import cli
from mvkp_jax.data import synthetic
from mvkp_jax.shapes import FAMILIES

def make_data(category: str, num_images: int, image_size: int, out: str | Path, *,
              seed: int = 0, backgrounds_dir: str | None = None,
              views_per_instance: int = synthetic.SceneConfig.views_per_instance,
              overwrite: bool = False, progress: bool = True,
              workers: int | None = None, split_fractions: Sequence[float] | None = None,
              hold_out_styles: bool = True, test_views_per_instance: int | None = None
              ) -> dict:
    """Generate the set and return a summary (directory, per-split counts, seconds).

    ``split_fractions`` (3 to 5 numbers summing to 1; None: ``SceneConfig``'s) are the
    instance fractions of (train, val, test[, test_ood[, test_appearance]]), and the image
    fractions when ``test_views_per_instance`` (the scored splits' views per instance;
    None: ``views_per_instance``) differs (``synthetic.instance_layout``).

    Raises:
      ConfigError: (from ``synthetic.generate``, before anything is written) fractions that
        are not 3 to 5 non-negative numbers summing to 1, or a test_ood fraction with
        ``hold_out_styles`` False, or views per instance below 1.
    """
    config = dataclasses.replace(synthetic.SceneConfig(), views_per_instance=views_per_instance,
                                 test_views_per_instance=test_views_per_instance)
    if split_fractions is not None:
        config = dataclasses.replace(config,
                                     split_fractions=tuple(float(f) for f in split_fractions))
    start = time.perf_counter()
    root = synthetic.generate(category, num_images, image_size, out, seed=seed,
                              backgrounds_dir=backgrounds_dir, config=config,
                              overwrite=overwrite, progress=progress, workers=workers,
                              hold_out_styles=hold_out_styles)
    meta = json.loads((root / "meta.json").read_text())
    return {"out": str(root), "counts": meta["counts"], "num_instances": meta["num_instances"],
            "seconds": round(time.perf_counter() - start, 2)}

def _define_flags() -> None:
    """The command line. Defined only when run as a program: importing ``make_data`` next to
    another entry point (tests do) must not define clashing flags such as --overwrite."""
    flags.DEFINE_enum("category", "chair", sorted(FAMILIES), "Object class.")
    flags.DEFINE_integer("num_images", 1000, "Images to generate.", lower_bound=1)
    flags.DEFINE_integer("image_size", 224, "Side of the square crops (pixels).", lower_bound=8)
    flags.DEFINE_string("out", None, "Output directory.", required=True)
    flags.DEFINE_integer("seed", 0, "Seed: same seed, same images.")
    flags.DEFINE_string("backgrounds_dir", None, "Optional directory of background photographs.")
    flags.DEFINE_integer("views_per_instance", synthetic.SceneConfig.views_per_instance,
                         "Images rendered per procedural instance.", lower_bound=1)
    flags.DEFINE_integer("test_views_per_instance", None, "Images per instance of the scored "
                         "splits (test, test_ood, test_appearance); default: "
                         "--views_per_instance. 1: one object per scored image.", lower_bound=1)
    flags.DEFINE_integer("workers", None, "Rendering processes (default: min(2, CPUs)); "
                         "the images are the same for any number.", lower_bound=1)
    flags.DEFINE_list("split_fractions", None, "Instance fractions of train,val,test"
                      "[,test_ood[,test_appearance]], summing to 1 (default: 0.8,0.1,0.1).")
    flags.DEFINE_bool("hold_out_styles", True, "Keep the family's held-out styles out of "
                      "train, val and test (False: every split draws from every style).")
    flags.DEFINE_bool("overwrite", False, "Regenerate a set made with other arguments "
                      "(deletes only the files this tool wrote).")
    flags.adopt_module_key_flags(cli)  # --verbose in --help


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    f = flags.FLAGS
    if f.backgrounds_dir and not Path(f.backgrounds_dir).is_dir():
        raise app.UsageError(f"--backgrounds_dir={f.backgrounds_dir} is not a directory")
    fractions = None
    if f.split_fractions is not None:
        try:
            fractions = [float(x) for x in f.split_fractions]
        except ValueError:
            raise app.UsageError(f"--split_fractions must be numbers; got "
                                 f"{','.join(f.split_fractions)}") from None
    summary = make_data(f.category, f.num_images, f.image_size, f.out, seed=f.seed,
                        backgrounds_dir=f.backgrounds_dir,
                        views_per_instance=f.views_per_instance, overwrite=f.overwrite,
                        workers=f.workers, split_fractions=fractions,
                        hold_out_styles=f.hold_out_styles,
                        test_views_per_instance=f.test_views_per_instance)
    print(json.dumps(summary))


if __name__ == "__main__":
    _define_flags()
    cli.run(main)
