"""Writers of tiny real-dataset fixtures in the datasets' exact on-disk formats.

Pascal3D+ / ObjectNet3D ``record`` files are written with ``scipy.io.savemat`` so that
``objects`` is a MATLAB 1xK struct array (a NumPy structured array of object fields), and
``anchors`` / ``viewpoint`` are nested structs, as MATLAB saves them. MATLAB v7.3 files are
written with h5py in MATLAB's HDF5 layout: a 512-byte MAT header in the user block, struct
arrays as groups whose fields hold object references into ``#refs#``, axes reversed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import cv2
import h5py
import numpy as np
import scipy.io

OBJECT_FIELDS = ("class", "bbox", "difficult", "truncated", "occluded", "cad_index",
                 "anchors", "viewpoint")
EMPTY = np.zeros((0, 0))


def viewpoint(azimuth: float = 0.0, elevation: float = 0.0, theta: float = 0.0,
              distance: float = 0.0, azimuth_coarse: float = 0.0,
              elevation_coarse: float = 0.0) -> dict[str, Any]:
    """A Pascal3D+ ``viewpoint`` struct (camera fields filled with typical values)."""
    return {"azimuth_coarse": float(azimuth_coarse), "elevation_coarse": float(elevation_coarse),
            "azimuth": float(azimuth), "elevation": float(elevation),
            "distance": float(distance), "focal": 1.0, "px": 250.0, "py": 180.0,
            "theta": float(theta), "error": 0.0, "interval_azimuth": 0.0,
            "interval_elevation": 0.0, "num_anchor": 0.0, "viewport": 2000.0}


def anchors(points: Mapping[str, tuple[float, float] | None],
            status: Mapping[str, int] | None = None) -> dict[str, Any]:
    """``anchors`` struct: one field per name, ``location`` 1x2 (MATLAB pixels) or empty."""
    status = status or {}
    return {name: {"location": EMPTY if xy is None else np.array([xy], dtype=np.float64),
                   "status": float(status.get(name, 1 if xy is not None else 0))}
            for name, xy in points.items()}


def pascal_object(cls: str, bbox: Sequence[float], *, view: Any = None,
                  points: dict[str, Any] | None = None, difficult: int = 0,
                  truncated: int = 0, occluded: int = 0, cad_index: int = 1) -> dict[str, Any]:
    """One element of ``record.objects`` (bbox 1-based [x1 y1 x2 y2])."""
    return {"class": cls, "bbox": np.array([bbox], dtype=np.float64),
            "difficult": float(difficult), "truncated": float(truncated),
            "occluded": float(occluded), "cad_index": float(cad_index),
            "anchors": EMPTY if points is None else points,
            "viewpoint": EMPTY if view is None else view}


def struct_array(elements: Sequence[Mapping[str, Any]], fields: Sequence[str]) -> np.ndarray:
    """A 1xK MATLAB struct array for ``savemat``."""
    arr = np.zeros((1, len(elements)), dtype=[(f, object) for f in fields])
    for k, element in enumerate(elements):
        arr[0, k] = tuple(element[f] for f in fields)
    return arr


def write_record(path: Path, filename: str, image_hw: tuple[int, int],
                 objects: Sequence[Mapping[str, Any]]) -> None:
    """A Pascal3D+ / ObjectNet3D annotation file with variable ``record``."""
    h, w = image_hw
    record = {"filename": filename, "folder": path.parent.name, "source": {"database": "x"},
              "size": {"width": float(w), "height": float(h), "depth": 3.0},
              "imgsize": np.array([[w, h, 3]], dtype=np.float64), "segmented": 0.0,
              "objects": struct_array(objects, OBJECT_FIELDS)}
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(path, {"record": record})


def write_image(path: Path, image_hw: tuple[int, int], seed: int = 0) -> np.ndarray:
    """A small smooth random JPEG (so resampling barely changes it); returns its RGB pixels."""
    coarse = np.random.default_rng(seed).uniform(0, 255, (4, 5, 3)).astype(np.float32)
    smooth = cv2.resize(coarse, image_hw[::-1], interpolation=cv2.INTER_CUBIC)
    rgb = np.clip(smooth, 0, 255).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return rgb


def write_lines(path: Path, lines: Sequence[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))


def _mat73_header() -> bytes:
    text = (f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: "
            f"{time.strftime('%a %b %d %H:%M:%S %Y')} HDF5 schema 1.00 .").encode()
    return text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"


def _mat73_node(parent: h5py.Group, refs: h5py.Group, name: str, value: Any) -> None:
    """Write ``value`` as MATLAB v7.3 does: axes reversed, MATLAB_class attributes."""
    if isinstance(value, dict):  # scalar struct: a group of fields
        group = parent.create_group(name)
        group.attrs["MATLAB_class"] = np.bytes_("struct")
        for key, item in value.items():
            _mat73_node(group, refs, key, item)
        return
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        group = parent.create_group(name)  # 1xK struct array: fields of references
        group.attrs["MATLAB_class"] = np.bytes_("struct")
        for key in value[0]:
            targets = []
            for v in value:
                _mat73_node(refs, refs, f"r{len(refs)}", v[key])
                targets.append(refs[f"r{len(refs) - 1}"].ref)
            group.create_dataset(key, data=np.array(targets, dtype=h5py.ref_dtype)
                                 .reshape(len(value), 1))
        return
    if isinstance(value, list):  # cell array
        targets = []
        for v in value:
            _mat73_node(refs, refs, f"r{len(refs)}", v)
            targets.append(refs[f"r{len(refs) - 1}"].ref)
        ds = parent.create_dataset(name, data=np.array(targets, dtype=h5py.ref_dtype)
                                   .reshape(len(value), 1))
        ds.attrs["MATLAB_class"] = np.bytes_("cell")
        return
    if isinstance(value, str):
        ds = parent.create_dataset(name, data=np.array([[ord(c)] for c in value], np.uint16))
        ds.attrs["MATLAB_class"] = np.bytes_("char")
        return
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0:  # MATLAB stores [] as its dimensions, flagged empty
        ds = parent.create_dataset(name, data=np.zeros(2, np.uint64))
        ds.attrs["MATLAB_empty"] = np.uint8(1)
    else:
        ds = parent.create_dataset(name, data=np.atleast_2d(arr).T)
    ds.attrs["MATLAB_class"] = np.bytes_("double")


def write_mat73(path: Path, variables: Mapping[str, Any]) -> None:
    """A MATLAB v7.3 (HDF5) file: dict -> struct, list of dicts -> struct array, list ->
    cell array, str -> char, arrays -> double."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        for name, value in variables.items():
            _mat73_node(f, refs, name, value)
    with open(path, "r+b") as f:
        f.write(_mat73_header())
