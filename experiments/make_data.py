r"""Generate the embedded real-like image set of one class (format: ``mvkp_jax.data.synthetic``).

  python -m experiments.make_data --category=chair --num_images=5000 --image_size=224 \
      --out=data/chair [--seed=0] [--backgrounds_dir=photos/] [--views_per_instance=8]

Re-running with the same arguments resumes an interrupted run; other arguments need
``--overwrite``, which deletes only the files this tool wrote. ``--out`` must be a new or
empty folder, or one this tool made (its meta.json): any other folder is refused untouched.
User errors end as one line and exit status 2 (``--verbose``: with the traceback).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from absl import app, flags

from experiments import cli
from mvkp_jax.data import synthetic
from mvkp_jax.shapes import FAMILIES

_CATEGORY = flags.DEFINE_enum("category", "chair", sorted(FAMILIES), "Object class.")
_NUM_IMAGES = flags.DEFINE_integer("num_images", 1000, "Images to generate.", lower_bound=1)
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 224, "Side of the square crops (pixels).",
                                   lower_bound=8)
_OUT = flags.DEFINE_string("out", None, "Output directory.", required=True)
_SEED = flags.DEFINE_integer("seed", 0, "Seed: same seed, same images.")
_BACKGROUNDS = flags.DEFINE_string("backgrounds_dir", None,
                                   "Optional directory of background photographs.")
_VIEWS = flags.DEFINE_integer("views_per_instance", synthetic.SceneConfig.views_per_instance,
                              "Images rendered per procedural instance.", lower_bound=1)
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Regenerate a set made with other arguments.")


def make_data(category: str, num_images: int, image_size: int, out: str | Path, *,
              seed: int = 0, backgrounds_dir: str | None = None,
              views_per_instance: int = synthetic.SceneConfig.views_per_instance,
              overwrite: bool = False, progress: bool = True) -> dict:
    """Generate the set and return a summary (directory, per-split counts, seconds)."""
    config = dataclasses.replace(synthetic.SceneConfig(), views_per_instance=views_per_instance)
    start = time.perf_counter()
    root = synthetic.generate(category, num_images, image_size, out, seed=seed,
                              backgrounds_dir=backgrounds_dir, config=config,
                              overwrite=overwrite, progress=progress)
    meta = json.loads((root / "meta.json").read_text())
    return {"out": str(root), "counts": meta["counts"], "num_instances": meta["num_instances"],
            "seconds": round(time.perf_counter() - start, 2)}


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if _BACKGROUNDS.value and not Path(_BACKGROUNDS.value).is_dir():
        raise app.UsageError(f"--backgrounds_dir={_BACKGROUNDS.value} is not a directory")
    summary = make_data(_CATEGORY.value, _NUM_IMAGES.value, _IMAGE_SIZE.value, _OUT.value,
                        seed=_SEED.value, backgrounds_dir=_BACKGROUNDS.value,
                        views_per_instance=_VIEWS.value, overwrite=_OVERWRITE.value)
    print(json.dumps(summary))


if __name__ == "__main__":
    cli.run(main)
