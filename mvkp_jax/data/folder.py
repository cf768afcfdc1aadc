"""A folder of the user's own labelled photos: its format, its loader and a writer.

Format of a folder ROOT (one category; the config's ``category`` says which)::

  ROOT/labels.csv      UTF-8 CSV with a header row, one row per object
  ROOT/<image files>   any layout; rows name them relative to ROOT (PNG, JPEG, ...)
  ROOT/meta.json       written by ``write_folder`` only; the loader ignores it

Columns of ``labels.csv`` (in any order; line 1 is the header, so the first object is on
line 2, the number every error names):

* ``image``: the image file, a path relative to ROOT (several rows may share one image).
* ``split``: the object's split. Training reads ``train``, ``val`` (model selection and
  stage 1's held-out PCK) and ``test`` (the report); any other name is loadable with
  ``load_folder`` but unused by training.
* ``azimuth``, ``elevation``, ``tilt``: the pose in degrees, in ``mvkp_jax.geometry``'s
  (Pascal3D+'s) convention: azimuth 0 sees the object's front (its keypoints named
  "left" on the image's left), 90 the side whose keypoints are named "right", 180 its
  back (the camera turns counter-clockwise seen from above); elevation > 0 looks down on
  it from above; a positive tilt turns the object counter-clockwise on screen. Ranges:
  azimuth [0, 360), elevation [-90, 90], tilt [-180, 180]. Required in every row.
* ``x1``, ``y1``, ``x2``, ``y2`` (optional, all four or none): the object's box in pixel
  edges, (0, 0) the image's top-left corner, x right, y down, inside the image
  (0 <= x1 < x2 <= width, 0 <= y1 < y2 <= height). Empty cells or no box columns: the
  whole image.
* ``<name>_x``, ``<name>_y`` (optional) for any of the category's keypoint names
  (``keypoints.get_schema(category).names``): the keypoint in image pixels, x right,
  y down, the top-left pixel's centre at (0.5, 0.5), inside the image. Both cells empty:
  not visible. A name without columns is not visible in any row.

Any other column, a keypoint name not in the schema, a missing image file, a non-numeric
or out-of-range angle, a box or keypoint outside its image raise ``FolderError`` naming the
line and the image. Loading reads each image of the split once (for its size).

Every object has a pose, so a folder trains stage 2 and the baseline. Stage 1 learns from
keypoints: a folder whose ``train`` rows have no visible keypoint is refused by
``require_keypoints`` for ``method="method"``, unless stage 1 was trained elsewhere (e.g.
on the synthetic set) and copied into the workdir first with
``workdir.copy_stage(synthetic_run, workdir, "descriptor")``, so that only stage 2 trains.

``write_folder`` exports any dataset of the project (a synthetic set's splits,
``real.RealDataset``) in this format, each example as a PNG of its crop.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from mvkp_jax import geometry
from mvkp_jax import keypoints as kp_lib
from mvkp_jax.data.ownership import read_owned_meta
from mvkp_jax.data.records import RealObject
from mvkp_jax.errors import ConfigError, UserError

LABELS = "labels.csv"
TOOL = "mvkp_jax.data.folder"
SOURCE = "folder"
ANGLE_COLUMNS = ("azimuth", "elevation", "tilt")
REQUIRED_COLUMNS = ("image", "split") + ANGLE_COLUMNS
BOX_COLUMNS = ("x1", "y1", "x2", "y2")
# (low, high, high included) per angle column
ANGLE_RANGES = {"azimuth": (0.0, 360.0, False), "elevation": (-90.0, 90.0, True),
                "tilt": (-180.0, 180.0, True)}


class FolderError(UserError, ValueError):
    """A labelled folder breaks the format; the message names the file, line and image."""


def keypoint_columns(category: str) -> list[str]:
    """The keypoint columns a ``category`` folder may have, in schema order."""
    return [f"{name}_{axis}" for name in kp_lib.get_schema(category).names
            for axis in ("x", "y")]


def _check_header(header: list[str], labels: Path, category: str) -> None:
    duplicated = sorted({c for c in header if header.count(c) > 1})
    if duplicated:
        raise FolderError(f"{labels}: repeated columns {duplicated}")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise FolderError(f"{labels}: missing columns {missing} (needs {list(REQUIRED_COLUMNS)})")
    box = [c for c in BOX_COLUMNS if c in header]
    if box and len(box) != len(BOX_COLUMNS):
        raise FolderError(f"{labels}: box columns {box} without the others: give all of "
                          f"{list(BOX_COLUMNS)} or none")
    known = set(REQUIRED_COLUMNS) | set(BOX_COLUMNS) | set(keypoint_columns(category))
    unknown = [c for c in header if c not in known]
    if unknown:
        names = kp_lib.get_schema(category).names
        raise FolderError(f"{labels}: unknown columns {unknown}; valid: "
                          f"{list(REQUIRED_COLUMNS)}, optional {list(BOX_COLUMNS)} and "
                          f"<name>_x, <name>_y for the {category} keypoints {list(names)}")
    half = [c for c in header if c.endswith(("_x", "_y")) and c in known
            and f"{c[:-2]}_{'y' if c.endswith('_x') else 'x'}" not in header]
    if half:
        raise FolderError(f"{labels}: keypoint columns {half} without their other coordinate")


class _Row:
    """One parsed row: ``where`` names it in errors."""

    def __init__(self, where: str, image: str, split: str, angles: np.ndarray,
                 box: np.ndarray | None, xy: np.ndarray, visible: np.ndarray):
        self.where, self.image, self.split = where, image, split
        self.angles, self.box, self.xy, self.visible = angles, box, xy, visible


def _number(cells: dict[str, str], column: str, where: str) -> float:
    text = cells[column].strip()
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise FolderError(f"{where}: {column} {text!r} is not a finite number")
    return value


def _parse_row(cells: dict[str, str], where: str, names: Sequence[str]) -> _Row:
    image = cells["image"].strip()
    if not image or os.path.isabs(image):
        raise FolderError(f"{where}: image {image!r} must be a path relative to the folder")
    split = cells["split"].strip()
    if not split:
        raise FolderError(f"{where}: empty split")
    angles = np.array([_number(cells, c, where) for c in ANGLE_COLUMNS])
    for column, value in zip(ANGLE_COLUMNS, angles):
        low, high, closed = ANGLE_RANGES[column]
        if not (low <= value <= high if closed else low <= value < high):
            raise FolderError(f"{where}: {column} {value:g} is outside "
                              f"[{low:g}, {high:g}{']' if closed else ')'} degrees")
    box = None
    if any(cells.get(c, "").strip() for c in BOX_COLUMNS):
        box = np.array([_number(cells, c, where) for c in BOX_COLUMNS])
        if box[2] <= box[0] or box[3] <= box[1]:
            raise FolderError(f"{where}: box {box.tolist()} needs x2 > x1 and y2 > y1")
    xy = np.full((len(names), 2), np.nan)
    for k, name in enumerate(names):
        pair = [cells.get(f"{name}_{a}", "").strip() for a in ("x", "y")]
        if all(pair):
            xy[k] = [_number(cells, f"{name}_{a}", where) for a in ("x", "y")]
        elif any(pair):
            raise FolderError(f"{where}: keypoint {name} has one coordinate; give both "
                              "(visible) or neither (not visible)")
    return _Row(where, image, split, angles, box, xy, np.isfinite(xy[:, 0]))


def read_labels(root: str | os.PathLike, category: str) -> list[_Row]:
    """Every row of ``root/labels.csv``, checked without opening the images."""
    labels = Path(root) / LABELS
    if not labels.is_file():
        raise FolderError(f"{labels} not found: a labelled folder needs it "
                          "(mvkp_jax.data.folder describes the format)")
    names = kp_lib.get_schema(category).names
    rows = []
    try:
        with open(labels, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = [c.strip() for c in next(reader, [])]
            _check_header(header, labels, category)
            for cells in reader:
                if not any(c.strip() for c in cells):
                    continue
                where = f"{labels} line {reader.line_num}"
                if len(cells) != len(header):
                    raise FolderError(f"{where}: {len(cells)} cells for {len(header)} columns")
                cell = dict(zip(header, cells))
                rows.append(_parse_row(cell, f"{where} ({cell['image'].strip()})", names))
    except (UnicodeDecodeError, csv.Error) as err:
        raise FolderError(f"{labels}: not a UTF-8 CSV file ({err})") from err
    return rows


def _image_size(path: Path, where: str) -> tuple[int, int]:
    """(height, width) of an image file."""
    if not path.is_file():
        raise FolderError(f"{where}: image file {path} not found")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FolderError(f"{where}: {path} is not a readable image")
    return image.shape[:2]


def load_folder(root: str | os.PathLike, category: str, split: str) -> list[RealObject]:
    """The objects of ``split`` in the labelled folder ``root`` (module docstring format).

    Raises:
      FolderError: naming the line and image of the first bad row, or when no row has
        ``split`` (naming the splits there are).
    """
    root = Path(root)
    rows = read_labels(root, category)
    chosen = [r for r in rows if r.split == split]
    if not chosen:
        present = sorted({r.split for r in rows})
        raise FolderError(f"{root / LABELS} has no row of split {split!r}; its splits: "
                          f"{present}")
    out, per_image = [], {}
    for row in chosen:
        path = root / row.image
        h, w = _image_size(path, row.where)
        box = np.array([0.0, 0.0, w, h]) if row.box is None else row.box
        if box[0] < 0 or box[1] < 0 or box[2] > w or box[3] > h:
            raise FolderError(f"{row.where}: box {box.tolist()} is outside the {w}x{h} image")
        seen = row.xy[row.visible]
        if np.any((seen < 0) | (seen > [w, h])):
            raise FolderError(f"{row.where}: keypoints outside the {w}x{h} image: "
                              f"{seen[np.any((seen < 0) | (seen > [w, h]), axis=1)].tolist()}")
        index = per_image.get(row.image, 0)
        per_image[row.image] = index + 1
        out.append(RealObject(source=SOURCE, image_id=row.image, image_path=path,
                              category=category, object_index=index, box=box,
                              angles=row.angles, has_pose=True, keypoints=row.xy,
                              keypoint_visible=row.visible))
    return out


def require_keypoints(objects: Sequence[RealObject], root: str | os.PathLike) -> None:
    """Raise ``ConfigError`` when no object has a visible keypoint (stage 1 has nothing to
    learn from), saying what to do."""
    if not any(np.any(o.keypoint_visible) for o in objects):
        raise ConfigError(
            f"{Path(root) / LABELS}: no training row has a visible keypoint, and stage 1 "
            "(method='method') learns from keypoints: add <name>_x, <name>_y columns, or "
            "train with method='baseline', or train stage 1 on the synthetic set and copy it "
            "into this workdir first (mvkp_jax.workdir.copy_stage(run, workdir, "
            "'descriptor'))")


def _fmt(value: float) -> str:
    """The shortest text that reads back as the same float32."""
    return np.format_float_positional(np.float32(value), trim="-")


def _rows_of(dataset, split: str, names: Sequence[str], root: Path, batch_size: int
             ) -> list[list[str]]:
    """Write ``dataset``'s crops under ``root/images/<split>/``; their ``labels.csv`` rows."""
    rows = []
    for start in range(0, len(dataset), batch_size):
        batch = dataset.batch(np.arange(start, min(start + batch_size, len(dataset))))
        if "has_pose" in batch and not np.all(batch["has_pose"]):
            raise ValueError(f"split {split!r} has images without a pose: every row of a "
                             "labelled folder needs one")
        if np.shape(batch["keypoints"])[1] != len(names):
            raise ValueError(f"split {split!r} has {np.shape(batch['keypoints'])[1]} "
                             f"keypoints; the schema has {len(names)}")
        for j in range(len(batch["image"])):
            pixels = np.clip(np.rint(np.asarray(batch["image"][j]) * 255.0), 0, 255)
            h, w = pixels.shape[:2]
            name = f"images/{split}/{start + j:06d}.png"
            if not cv2.imwrite(str(root / name),
                               cv2.cvtColor(pixels.astype(np.uint8), cv2.COLOR_RGB2BGR)):
                raise OSError(f"could not write {root / name}")
            az, el, tilt = (float(a) for a in batch["angles"][j])
            row = [name, split, _fmt(geometry.wrap_azimuth(np.float32(az))), _fmt(el),
                   _fmt(tilt), "0", "0", str(w), str(h)]
            xy, visible = np.asarray(batch["keypoints"][j]), batch["keypoint_visible"][j]
            for k in range(len(names)):
                x, y = xy[k]
                shown = bool(visible[k]) and 0 <= x < w and 0 <= y < h
                row += [_fmt(x), _fmt(y)] if shown else ["", ""]
            rows.append(row)
    return rows


def write_folder(out: str | os.PathLike, splits: Mapping[str, object], category: str, *,
                 batch_size: int = 64) -> Path:
    """Export datasets as a labelled folder ``out``: ``splits`` maps split names to datasets
    (``len`` and ``batch(indices)`` in the ``batch`` format, e.g.
    ``synthetic_format.load_synthetic(root, "train")`` or a ``real.RealDataset``). Each
    example becomes ``images/<split>/NNNNNN.png`` (its crop) with the whole image as its box
    and its visible keypoints inside the crop.

    Written into a temporary folder beside ``out``, then renamed to it. ``out`` may be
    missing, empty, or a folder this function wrote (replaced); anything else is refused
    before writing (``DirectoryNotOwnedError``).
    """
    out = Path(out)
    read_owned_meta(out, TOOL)
    names = kp_lib.get_schema(category).names
    for split, dataset in splits.items():
        if getattr(dataset, "category", category) != category:
            raise ValueError(f"split {split!r} holds {dataset.category} images, not {category}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    old = None
    try:
        rows = []
        for split, dataset in splits.items():
            (tmp / "images" / split).mkdir(parents=True)
            rows += _rows_of(dataset, split, names, tmp, batch_size)
        with open(tmp / LABELS, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow([*REQUIRED_COLUMNS, *BOX_COLUMNS, *keypoint_columns(category)])
            writer.writerows(rows)
        (tmp / "meta.json").write_text(json.dumps(
            {"tool": TOOL, "category": category,
             "counts": {s: len(d) for s, d in splits.items()}}, indent=2) + "\n")
        os.chmod(tmp, 0o777 & ~_umask())
        if out.exists() and any(out.iterdir()):  # our own folder (read_owned_meta)
            old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".old"))
            os.replace(out, old)
        os.replace(tmp, out)  # onto a missing or empty folder
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not out.exists():
            os.replace(old, out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
