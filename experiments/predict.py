r"""Predict viewpoints of object crops with a trained workdir (the method or the baseline) or
a model bundle (``--model``: a shipped model's name or a bundle folder; see
``mvkp_jax.pretrained``). Exactly one of ``--workdir`` and ``--model`` is given.

  python -m experiments.predict --workdir=runs/demo --images='crops/*.png' --output=pred.jsonl
  python -m experiments.predict --model=chair --images='crops/*.png' --output=pred.jsonl
  python -m experiments.predict --workdir=runs/demo --images='photos/*.jpg' \
      --boxes=boxes.json --output=pred.jsonl

One JSON line per image: {"image", "azimuth", "elevation", "tilt", "confidence",
"raw_confidence", "calibrated", "ood_score", "in_distribution"} (degrees, the Pascal3D+
convention; "confidence" is P(geodesic error < pi/6), calibrated on the validation split when
"calibrated" is true; "ood_score" and "in_distribution" are ``mvkp_jax.inference``'s input
check, null for the baseline). Images are read upright (their EXIF orientation applied).
``--images`` is a glob, or one file whose name may hold glob characters. ``--boxes`` maps an
image path (matched as resolved, so ``./a.png`` is ``a.png``) or a file name (when one image
has it) to [x1, y1, x2, y2] in pixels; the image is cropped to it first with the training
preprocessing. Keys that match no image are listed in one warning line and their images
predicted whole. Each image is decoded and cropped to the model's input size on its own, so
large photos do not pile up in memory.

Nothing is destroyed (``mvkp_jax.output_file``): ``--output=-`` writes to standard output, a
FIFO or character device is written through; otherwise the output is written to a temporary
file beside it and renamed (with ``--overwrite``) or linked exclusively (without: a file that
appeared there meanwhile is left as it is and the run refused) at the end, so a failed run
leaves no partial file. Refused before any work: an output that is one of the inputs, a
directory, a block device, a symbolic link to nothing, an existing file of the workdir (or
bundle) or anything inside its ``checkpoints/``, a folder that cannot be written, and an
existing output without ``--overwrite``. An image that cannot be used (missing, not decodable,
an unsupported pixel type, float values outside [0, 1], too small, a box with less than half
of its area inside the image) is reported by file name and skipped.

Exit status: 0 when at least one image was predicted, 1 when none could be, 2 on a user
error (bad flag or path; one line on stderr).
"""

import glob
import json
import os
import sys
from pathlib import Path

from absl import app, flags

from mvkp_jax import cli
from mvkp_jax import image_files, output_file, runtime
from mvkp_jax import workdir as wd
from mvkp_jax.inference import PoseEstimator

_WORKDIR = flags.DEFINE_string("workdir", None, "Trained workdir (or give --model).")
_MODEL = flags.DEFINE_string("model", None, "A shipped model's name (python -m "
                             "mvkp_jax.pretrained list) or a model bundle folder (or give "
                             "--workdir).")
_IMAGES = flags.DEFINE_string("images", None, "Glob of image files, e.g. 'crops/*.png'.",
                              required=True)
_OUTPUT = flags.DEFINE_string("output", None, "Output JSONL file ('-': standard output).",
                              required=True)
_BOXES = flags.DEFINE_string("boxes", None, "Optional JSON file {image: [x1, y1, x2, y2]}.")
_BATCH = flags.DEFINE_integer("batch_size", 8, "Images per forward pass (> 0).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace an existing --output file.")

RECORD_KEYS = ("azimuth", "elevation", "tilt", "confidence", "raw_confidence")
MAX_LISTED = 5  # unmatched box keys named in the warning line


def _is_within(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
        return True
    except ValueError:
        return False


def check_output(output: str, inputs: list[str], *, overwrite: bool,
                 workdir: str | None = None) -> output_file.Output:
    """Where the output goes, once it is known not to destroy anything
    (``output_file.resolve``, which refuses directories, existing files without
    ``overwrite`` and unwritable folders).

    Also raises a ``UserError`` for one of ``inputs``, an existing file of the workdir, or
    any path inside the workdir's ``checkpoints/`` (a stray file there would read as a
    corrupt checkpoint).
    """
    out = output_file.resolve(output, overwrite=overwrite)
    if out.kind != "file":
        return out
    for path in inputs:
        if os.path.realpath(path) == str(out.target):
            raise output_file.OutputError(f"--output={output} is one of the inputs ({path}); "
                                          "choose another file")
    if workdir is not None:
        root = Path(os.path.realpath(workdir))
        if _is_within(out.target, Path(os.path.realpath(wd.checkpoints_dir(root)))):
            raise output_file.OutputError(f"--output={output} is inside the checkpoints of "
                                          f"{workdir}; choose a file outside them")
        if out.target.exists() and _is_within(out.target, root):
            raise output_file.OutputError(f"--output={output} is a file of the workdir "
                                          f"{workdir}; choose a file outside it")
    return out


def _record(result: dict, i: int) -> dict:
    """One JSON line's fields for the i-th prediction (no NaN: unknown is null)."""
    ood = float(result["ood_score"][i])
    inside = result["in_distribution"][i]
    return {"image": result["image"][i], **{k: float(result[k][i]) for k in RECORD_KEYS},
            "calibrated": bool(result["calibrated"][i]),
            "ood_score": ood if ood == ood else None,
            "in_distribution": None if inside is None else bool(inside)}


def predict_files(estimator: PoseEstimator, paths: list[str], boxes: dict, output: str,
                  batch_size: int, *, overwrite: bool = False) -> tuple[int, list[str]]:
    """Predict every usable image and write the JSONL (only if one was predicted).

    Returns (images written, skipped paths); each skip is reported on stderr with its reason.
    """
    folder = estimator.workdir or estimator.bundle
    out = check_output(output, paths, overwrite=overwrite,
                       workdir=None if folder is None else str(folder))
    skipped = []

    def skip(path, err):
        print(f"skipping {path}: {cli.one_line(err)}", file=sys.stderr, flush=True)
        skipped.append(path)

    boxes, unmatched = image_files.match_boxes(paths, boxes)
    if unmatched:
        listed = ", ".join(unmatched[:MAX_LISTED]) + (", ..." if len(unmatched) > MAX_LISTED
                                                      else "")
        print(f"warning: {len(unmatched)} --boxes key(s) match no image (by resolved path or "
              f"a file name only one image has): {listed}", file=sys.stderr, flush=True)
    result = estimator.predict_files(paths, boxes, batch_size=batch_size, on_error=skip)
    records = [_record(result, i) for i in range(len(result["image"]))]
    if records:
        lines = (json.dumps(record, allow_nan=False) + "\n" for record in records)
        output_file.write_lines(out, lines, overwrite=overwrite)
    return len(records), skipped


def _image_paths(images: str) -> list[str]:
    """``--images`` as files: an existing path as it is (``[`` and ``]`` are legal in file
    names), else the glob's matches, sorted."""
    if os.path.isdir(images):
        raise app.UsageError(f"--images={images} is a directory; give a glob such as "
                             f"'{os.path.join(images, '*.png')}'")
    matches = [images] if os.path.lexists(images) else sorted(glob.glob(images))
    if not matches:
        raise app.UsageError(f"--images={images!r} matches no file")
    return matches


def _read_boxes(path: str | None) -> dict:
    if not path:
        return {}
    try:
        boxes = json.loads(Path(path).read_text())
    except OSError as err:
        raise app.UsageError(f"--boxes={path}: cannot read it ({err.strerror})") from err
    except json.JSONDecodeError as err:
        raise app.UsageError(f"--boxes={path} is not valid JSON ({err})") from err
    if not isinstance(boxes, dict):
        raise app.UsageError(f"--boxes={path} must hold a JSON object {{image: [x1, y1, x2, "
                             f"y2]}}; got {type(boxes).__name__}")
    return boxes


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if _BATCH.value <= 0:
        raise app.UsageError(f"--batch_size must be positive; got {_BATCH.value}")
    if (_WORKDIR.value is None) == (_MODEL.value is None):
        raise app.UsageError("give exactly one of --workdir (a trained workdir) and --model (a "
                             "shipped model's name or a bundle folder)")
    matches = _image_paths(_IMAGES.value)
    if _WORKDIR.value is not None and not Path(_WORKDIR.value).is_dir():
        raise app.UsageError(f"--workdir={_WORKDIR.value} is not a directory")
    folder = _WORKDIR.value
    if _MODEL.value is not None:
        from mvkp_jax.pretrained.find import resolve  # a missing model fails before any work

        folder = str(resolve(_MODEL.value))
    paths = [p for p in matches if not os.path.isdir(p)]
    for p in sorted(set(matches) - set(paths)):
        print(f"skipping {p}: a directory, not an image", file=sys.stderr)
    boxes = _read_boxes(_BOXES.value)
    inputs = paths + ([_BOXES.value] if _BOXES.value else [])
    check_output(_OUTPUT.value, inputs, overwrite=_OVERWRITE.value, workdir=folder)
    runtime.quiet_library_logs()
    estimator = (PoseEstimator.from_checkpoint(_WORKDIR.value) if _MODEL.value is None
                 else PoseEstimator.from_pretrained(folder))  # both turn on the XLA cache
    written, skipped = predict_files(estimator, paths, boxes, _OUTPUT.value, _BATCH.value,
                                     overwrite=_OVERWRITE.value)
    skipped += sorted(set(matches) - set(paths))
    if not written:
        print(f"no image could be predicted ({len(skipped)} skipped); nothing written",
              file=sys.stderr)
        sys.exit(1)
    # With --output=- the predictions are standard output: the summary goes to stderr.
    print(f"wrote {written} predictions to {_OUTPUT.value}; skipped {len(skipped)} "
          f"image(s){': ' + ', '.join(skipped) if skipped else ''}",
          file=sys.stderr if _OUTPUT.value == output_file.STDOUT else sys.stdout)


if __name__ == "__main__":
    cli.run(main)
