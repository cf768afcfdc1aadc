"""AVP-n (joint detection and viewpoint) of a detections file against Pascal3D+ VOC12 val.

Detections file, JSON or CSV (by suffix), one detection of the evaluated class per entry:

* JSON: ``[{"image_id": "2008_000123", "box": [x1, y1, x2, y2], "score": 0.9,
  "azimuth": 30.0}, ...]``, or ``{"box_format": "voc", "detections": [...]}``;
* CSV with a header: ``image_id,x1,y1,x2,y2,score,azimuth``.

``image_id`` is the VOC id (file name without extension). ``azimuth`` is in degrees in the
``geometry`` convention. Boxes are pixel edges, 0-based (``box_format="edges"``, the
convention of ``RealObject.box``), or VOC's 1-based inclusive indices (``"voc"``), which
are converted to edges as ``(x1 - 1, y1 - 1, x2, y2)``; IoU is then computed on edges.

Ground truth: every object of the class in the VOC12 val images (Pascal3D+ ``pascal_val``).
Protocol ``"easy"`` (default; docs/method.md section 6: non-occluded, non-truncated) marks
occluded, truncated, difficult and pose-less objects as difficult, which VOC scoring
ignores (a detection on them is neither a true nor a false positive); ``"voc"`` ignores
only difficult and pose-less objects.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from mvkp_jax import metrics
from mvkp_jax.data import pascal3d
from mvkp_jax.data.records import RealObject

BOX_FORMATS = ("edges", "voc")
PROTOCOLS = ("easy", "voc")
CSV_COLUMNS = ("image_id", "x1", "y1", "x2", "y2", "score", "azimuth")


def _detection(entry: dict, where: str, box_format: str) -> metrics.Detection:
    try:
        box = np.asarray(entry["box"], dtype=np.float64).reshape(4)
        score, azimuth = float(entry["score"]), float(entry["azimuth"])
        image_id = str(entry["image_id"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{where}: expected image_id, box [x1, y1, x2, y2], score, azimuth; "
                         f"got {entry!r:.120} ({err})") from None
    if not (np.all(np.isfinite(box)) and np.isfinite(score) and np.isfinite(azimuth)):
        raise ValueError(f"{where}: non-finite box, score or azimuth in {entry!r:.120}")
    if box_format == "voc":
        box = box + np.array([-1.0, -1.0, 0.0, 0.0])
    return metrics.Detection(image_id, tuple(float(v) for v in box), score, azimuth)


def load_detections(path: str | os.PathLike, *, box_format: str | None = None
                    ) -> list[metrics.Detection]:
    """Read a detections file (format above) -> detections with edge boxes.

    Args:
      path: a ``.json`` or ``.csv`` file.
      box_format: "edges" or "voc"; None = the JSON file's ``box_format`` or "edges".
    Raises:
      ValueError: naming the file and the entry (JSON index or CSV line) that is malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"detections file not found: {path}")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None
        if isinstance(data, dict):
            box_format = box_format or data.get("box_format")
            data = data.get("detections")
        if not isinstance(data, list):
            raise ValueError(f"{path}: expected a list of detections or "
                             f"{{'detections': [...]}}")
        entries = [(f"{path}: detection [{i}]", e) for i, e in enumerate(data)]
    elif path.suffix.lower() == ".csv":
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or set(CSV_COLUMNS) - set(reader.fieldnames):
                raise ValueError(f"{path}: CSV header must hold {list(CSV_COLUMNS)}; "
                                 f"got {reader.fieldnames}")
            entries = [(f"{path}:{n}", {"image_id": r["image_id"], "score": r["score"],
                                        "azimuth": r["azimuth"],
                                        "box": [r["x1"], r["y1"], r["x2"], r["y2"]]})
                       for n, r in enumerate(reader, start=2)]
    else:
        raise ValueError(f"{path}: detections must be .json or .csv")
    box_format = box_format or "edges"
    if box_format not in BOX_FORMATS:
        raise ValueError(f"{path}: box_format must be one of {BOX_FORMATS}; got {box_format!r}")
    return [_detection(e, where, box_format) for where, e in entries]


def ground_truth(objects: Iterable[RealObject], protocol: str = "easy"
                 ) -> list[metrics.GroundTruth]:
    """Pascal3D+ objects -> AVP ground truth; ignored objects are marked difficult."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}; got {protocol!r}")
    out = []
    for o in objects:
        ignored = o.difficult or not o.has_pose or (
            protocol == "easy" and not pascal3d.is_easy(o))
        out.append(metrics.GroundTruth(o.image_id, tuple(float(v) for v in o.box),
                                       float(o.angles[0]), bool(ignored)))
    return out


def evaluate_detections(detections_path: str | os.PathLike, root: str | os.PathLike,
                        category: str, num_views: Sequence[int] = (4, 8, 16, 24), *,
                        protocol: str = "easy", box_format: str | None = None
                        ) -> dict[int, dict[str, float | int]]:
    """AP and AVP-n of a detections file on Pascal3D+ VOC12 val, for each n in ``num_views``.

    Returns:
      ``{n: metrics.average_viewpoint_precision(...)}``.
    """
    dets = load_detections(detections_path, box_format=box_format)
    objects = pascal3d.load_pascal3d(root, category, "pascal_val", keep_without_pose=True)
    gt = ground_truth(objects, protocol)
    return {int(n): metrics.average_viewpoint_precision(dets, gt, int(n), voc_plus_one=False)
            for n in num_views}


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m mvkp_jax.data.detections DETS ROOT CATEGORY [--views 4 8 16 24]``."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("detections", help="detections .json or .csv")
    parser.add_argument("root", help="Pascal3D+ release 1.1 root")
    parser.add_argument("category", help="chair, sofa or table")
    parser.add_argument("--views", type=int, nargs="+", default=[4, 8, 16, 24])
    parser.add_argument("--protocol", choices=PROTOCOLS, default="easy")
    parser.add_argument("--box_format", choices=BOX_FORMATS, default=None)
    args = parser.parse_args(argv)
    result = evaluate_detections(args.detections, args.root, args.category, args.views,
                                 protocol=args.protocol, box_format=args.box_format)
    print(json.dumps({f"avp{n}": r for n, r in result.items()}, indent=1))


if __name__ == "__main__":
    main()
