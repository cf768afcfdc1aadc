r"""Predict viewpoints of object crops with a trained workdir.

  python -m experiments.predict --workdir=runs/demo --images='crops/*.png' --output=pred.jsonl
  python -m experiments.predict --workdir=runs/demo --images='photos/*.jpg' \
      --boxes=boxes.json --output=pred.jsonl

One JSON line per image: {"image", "azimuth", "elevation", "tilt", "confidence"} (degrees,
the Pascal3D+ convention). ``--boxes`` maps an image path (or file name) to [x1, y1, x2, y2]
in pixels; the image is cropped to it first with the training preprocessing. Images that
cannot be decoded are reported by name and skipped; the others are still predicted.
"""

import glob
import json
from pathlib import Path

import cv2
import numpy as np
from absl import app, flags, logging

from mvkp_jax import preprocess, runtime
from mvkp_jax.inference import PoseEstimator

_WORKDIR = flags.DEFINE_string("workdir", None, "Trained workdir.", required=True)
_IMAGES = flags.DEFINE_string("images", None, "Glob of image files.", required=True)
_OUTPUT = flags.DEFINE_string("output", None, "Output JSONL file.", required=True)
_BOXES = flags.DEFINE_string("boxes", None, "Optional JSON {image: [x1, y1, x2, y2]}.")
_BATCH = flags.DEFINE_integer("batch_size", 8, "Images per forward pass.")


def read_crop(path: str, box, size: int) -> np.ndarray | None:
    """RGB image (cropped to ``box`` if given), or None when it cannot be decoded."""
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    elif image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    image = preprocess.to_float_image(image)
    if box is not None:
        image, _, _ = preprocess.crop_and_resize(image, tuple(float(v) for v in box), size)
    return image


def predict_files(estimator: PoseEstimator, paths: list[str], boxes: dict, output: str,
                  batch_size: int) -> tuple[int, list[str]]:
    """Write one JSON line per decodable image; returns (written, skipped paths)."""
    skipped, written = [], 0
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    with open(output, "w") as out:
        for start in range(0, len(paths), batch_size):
            chunk, crops = [], []
            for path in paths[start:start + batch_size]:
                box = boxes.get(path, boxes.get(Path(path).name))
                crop = read_crop(path, box, estimator.image_size)
                if crop is None:
                    logging.warning("skipping %s: not a decodable image", path)
                    skipped.append(path)
                    continue
                chunk.append(path)
                crops.append(crop)
            if not crops:
                continue
            result = estimator.predict(crops)
            for i, path in enumerate(chunk):
                out.write(json.dumps({"image": path, **{k: float(result[k][i]) for k in
                                      ("azimuth", "elevation", "tilt", "confidence")}}) + "\n")
                written += 1
    return written, skipped


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    paths = sorted(glob.glob(_IMAGES.value))
    if not paths:
        raise app.UsageError(f"--images={_IMAGES.value!r} matches no file")
    boxes = json.loads(Path(_BOXES.value).read_text()) if _BOXES.value else {}
    estimator = PoseEstimator.from_checkpoint(_WORKDIR.value)
    written, skipped = predict_files(estimator, paths, boxes, _OUTPUT.value, _BATCH.value)
    print(f"wrote {written} predictions to {_OUTPUT.value}; skipped {len(skipped)} "
          f"undecodable image(s){': ' + ', '.join(skipped) if skipped else ''}")


if __name__ == "__main__":
    app.run(main)
