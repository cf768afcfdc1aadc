"""End-to-end speed of the synthetic set writer: mesh building, rendering, backgrounds,
cropping and PNG writing, in images per second.

  python -m benchmarks.make_data [--quick] [--category chair] [--size 224]

The full run writes a 5,000-image set (the size the brief asks to take minutes); --quick
writes 300 images and extrapolates.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from absl import app, flags

from benchmarks.harness import check_outputs, default_output, format_table, write_results
from mvkp_jax.data import synthetic

QUICK = flags.DEFINE_bool("quick", False, "300 images instead of 5,000")
CATEGORY = flags.DEFINE_string("category", "chair", "class to generate")
SIZE = flags.DEFINE_integer("size", 224, "image size in pixels")
OUTPUT = flags.DEFINE_string("output", str(default_output("make_data")), "result JSON")
RECORD = flags.DEFINE_bool("record", False, "also write the tracked benchmarks/results/make_data.json")


def time_generation(category: str, num_images: int, size: int) -> dict:
    """Generate a set into a temporary directory and time it."""
    tmp = Path(tempfile.mkdtemp(prefix="mvkp_make_data_"))
    try:
        start = time.perf_counter()
        synthetic.generate(category, num_images, size, tmp / category, seed=0, progress=False)
        seconds = time.perf_counter() - start
        disk = sum(p.stat().st_size for p in (tmp / category).rglob("*") if p.is_file())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rate = num_images / seconds
    return {"case": f"{category} {size}px", "images": num_images, "seconds": seconds,
            "images_per_s": rate, "minutes_per_5000": 5000 / rate / 60,
            "mb_per_1000": disk / num_images * 1000 / 2**20}


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    try:
        check_outputs("make_data", OUTPUT.value, RECORD.value)
    except ValueError as err:
        raise app.UsageError(str(err)) from err
    n = 300 if QUICK.value else 5000
    rows = [time_generation(CATEGORY.value, n, SIZE.value)]
    print(format_table(rows))
    extra = {"quick": QUICK.value,
             "views_per_instance": synthetic.SceneConfig.views_per_instance}
    for path in write_results("make_data", rows, extra=extra, output=OUTPUT.value,
                              record=RECORD.value):
        print(f"wrote {path}")


if __name__ == "__main__":
    app.run(main)
