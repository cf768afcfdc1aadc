"""End-to-end speed of the synthetic set writer: mesh building, rendering, backgrounds,
cropping and PNG writing, in images per second.

  python -m benchmarks.make_data [--quick] [--category=chair] [--size=224]

The full run writes a 5,000-image set (the size the brief asks to take minutes); --quick
writes 300 images and extrapolates.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from absl import app, flags

from benchmarks import bench_flags
from benchmarks.bench_flags import check_outputs
from benchmarks.harness import format_table, write_results
from mvkp_jax import cli
from mvkp_jax.data import synthetic


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """This benchmark's flags (``bench_flags``: defined only when it runs as a command)."""
    fv = flag_values
    flags.DEFINE_bool("quick", False, "300 images instead of 5,000.", flag_values=fv)
    flags.DEFINE_string("category", "chair", "Class to generate.", flag_values=fv)
    flags.DEFINE_integer("size", 224, "Image size in pixels.", lower_bound=1, flag_values=fv)
    bench_flags.define_output_flags("make_data", fv)
    flags.adopt_module_key_flags(bench_flags, flag_values=fv)
    flags.adopt_module_key_flags(cli, flag_values=fv)  # --verbose in --help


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
    args = flags.FLAGS
    check_outputs("make_data", args.output, args.record)
    n = 300 if args.quick else 5000
    rows = [time_generation(args.category, n, args.size)]
    print(format_table(rows))
    extra = {"quick": args.quick,
             "views_per_instance": synthetic.SceneConfig.views_per_instance}
    for path in write_results("make_data", rows, extra=extra, output=args.output,
                              record=args.record):
        print(f"wrote {path}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
