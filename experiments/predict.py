r"""Predict viewpoints of object crops with a trained workdir (the method or the baseline).

  python -m experiments.predict --workdir=runs/demo --images='crops/*.png' --output=pred.jsonl
  python -m experiments.predict --workdir=runs/demo --images='photos/*.jpg' \
      --boxes=boxes.json --output=pred.jsonl

One JSON line per image: {"image", "azimuth", "elevation", "tilt", "confidence",
"raw_confidence", "calibrated"} (degrees, the Pascal3D+ convention; "confidence" is
P(geodesic error < pi/6), calibrated on the validation split when "calibrated" is true).
``--boxes`` maps an image path (or file name) to [x1, y1, x2, y2] in pixels; the image is
cropped to it first with the training preprocessing. Each image is decoded and cropped to the
model's input size on its own, so large photos do not pile up in memory.

Nothing is destroyed: the output is written to a temporary file beside it and renamed at the
end, so a failed run leaves no partial file; an output that is one of the inputs, a
directory, or a file of the workdir is refused, and an existing output is replaced only with
``--overwrite``. An image that cannot be used (not decodable, an unsupported pixel type,
float values outside [0, 1], too small) is reported by file name and skipped.

Exit status: 0 when at least one image was predicted, 1 when none could be, 2 on a user
error (bad flag or path; one line on stderr).
"""

import glob
import json
import os
import sys
import tempfile
from pathlib import Path

from absl import app, flags

from experiments import cli
from mvkp_jax import runtime
from mvkp_jax.inference import PoseEstimator

_WORKDIR = flags.DEFINE_string("workdir", None, "Trained workdir.", required=True)
_IMAGES = flags.DEFINE_string("images", None, "Glob of image files, e.g. 'crops/*.png'.",
                              required=True)
_OUTPUT = flags.DEFINE_string("output", None, "Output JSONL file.", required=True)
_BOXES = flags.DEFINE_string("boxes", None, "Optional JSON file {image: [x1, y1, x2, y2]}.")
_BATCH = flags.DEFINE_integer("batch_size", 8, "Images per forward pass (> 0).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace an existing --output file.")

RECORD_KEYS = ("azimuth", "elevation", "tilt", "confidence", "raw_confidence")


def _is_within(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
        return True
    except ValueError:
        return False


def check_output(output: str, inputs: list[str], *, overwrite: bool,
                 workdir: str | None = None) -> Path:
    """The output path, once it is known not to destroy anything.

    Raises ``app.UsageError`` for a directory, one of ``inputs``, an existing file of the
    workdir, or an existing file without ``overwrite``.
    """
    out = Path(output)
    if out.is_dir():
        raise app.UsageError(f"--output={output} is a directory; give a file name")
    resolved = out.resolve()
    for path in inputs:
        if Path(path).resolve() == resolved:
            raise app.UsageError(f"--output={output} is one of the inputs ({path}); "
                                 "choose another file")
    if workdir is not None and out.exists() and _is_within(resolved, Path(workdir).resolve()):
        raise app.UsageError(f"--output={output} is a file of the workdir {workdir}; "
                             "choose a file outside it")
    if out.exists() and not overwrite:
        raise app.UsageError(f"--output={output} exists; pass --overwrite to replace it")
    return out


def write_jsonl_atomic(path: Path, records: list[dict]) -> None:
    """Write one JSON line per record to a temporary file beside ``path``, then rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            for record in records:
                f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def predict_files(estimator: PoseEstimator, paths: list[str], boxes: dict, output: str,
                  batch_size: int, *, overwrite: bool = False) -> tuple[int, list[str]]:
    """Predict every usable image and write the JSONL (only if one was predicted).

    Returns (images written, skipped paths); each skip is reported on stderr with its reason.
    """
    out = check_output(output, paths, overwrite=overwrite,
                       workdir=None if estimator.workdir is None else str(estimator.workdir))
    skipped = []

    def skip(path, err):
        print(f"skipping {path}: {cli.one_line(err)}", file=sys.stderr, flush=True)
        skipped.append(path)

    result = estimator.predict_files(paths, boxes, batch_size=batch_size, on_error=skip)
    records = [{"image": path, **{k: float(result[k][i]) for k in RECORD_KEYS},
                "calibrated": bool(result["calibrated"][i])}
               for i, path in enumerate(result["image"])]
    if records:
        write_jsonl_atomic(out, records)
    return len(records), skipped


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
    if os.path.isdir(_IMAGES.value):
        raise app.UsageError(f"--images={_IMAGES.value} is a directory; give a glob such as "
                             f"'{os.path.join(_IMAGES.value, '*.png')}'")
    matches = sorted(glob.glob(_IMAGES.value))
    if not matches:
        raise app.UsageError(f"--images={_IMAGES.value!r} matches no file")
    if not Path(_WORKDIR.value).is_dir():
        raise app.UsageError(f"--workdir={_WORKDIR.value} is not a directory")
    paths = [p for p in matches if not os.path.isdir(p)]
    for p in sorted(set(matches) - set(paths)):
        print(f"skipping {p}: a directory, not an image", file=sys.stderr)
    boxes = _read_boxes(_BOXES.value)
    inputs = paths + ([_BOXES.value] if _BOXES.value else [])
    check_output(_OUTPUT.value, inputs, overwrite=_OVERWRITE.value, workdir=_WORKDIR.value)
    runtime.quiet_library_logs()
    estimator = PoseEstimator.from_checkpoint(_WORKDIR.value)  # turns on the XLA cache
    written, skipped = predict_files(estimator, paths, boxes, _OUTPUT.value, _BATCH.value,
                                     overwrite=_OVERWRITE.value)
    skipped += sorted(set(matches) - set(paths))
    if not written:
        print(f"no image could be predicted ({len(skipped)} skipped); nothing written",
              file=sys.stderr)
        sys.exit(1)
    print(f"wrote {written} predictions to {_OUTPUT.value}; skipped {len(skipped)} "
          f"image(s){': ' + ', '.join(skipped) if skipped else ''}")


if __name__ == "__main__":
    cli.run(main)
