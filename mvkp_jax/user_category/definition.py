"""A user category's folder: what ``experiments.from_mesh`` writes and the registry reads.

``DIR/`` holds

* ``category.json``: the definition (``FORMAT_VERSION``): ``name``, ``mode`` (``instance``
  or ``category``: how far the family deforms the mesh), ``frame`` (the up and front axes
  of the source file, whether they were guessed, the 4x4 transform into the project
  frame), ``keypoints`` (``names``, ``points`` (N, 3) in the project frame, left-right
  ``pairs``, ``source`` auto or csv), ``schema`` (``midpoints``, ``edges``,
  ``part_groups``), ``symmetry`` (``azimuth_order`` of ``shapes.symmetry``, ``left_right``,
  ``front_back``, ``flip_allowed``: whether the mirror flip of training and test time is
  right for it) and ``version`` (a hash of the mesh and the definition: a synthetic set made
  from another mesh under the same name is never reused);
* ``mesh.ply``: the normalised mesh (project frame: +y up, front +x, "left" +z, centred,
  bounding-box diagonal 1);
* ``frame.png``: the normalised mesh from a few views with its keypoints, for a check;
* ``manifest.json``: ``{"tool": TOOL, "files": [...]}``: the folder is this tool's, and
  ``--overwrite`` deletes only the files listed there.

The schema has no seat or backrest faces: ``seat_quad`` is degenerate (``NO_FACE``), so the
real-image pruning of ``keypoints.prune_real_points`` (zero signed area) removes nothing.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from mvkp_jax import atomic
from mvkp_jax.keypoints import CATEGORIES, KeypointSchema

TOOL = "mvkp_jax.user_category"
FORMAT_VERSION = 1
DEFINITION_FILE = "category.json"
MESH_FILE = "mesh.ply"
PREVIEW_FILE = "frame.png"
MANIFEST_FILE = "manifest.json"
MODES = ("instance", "category")
NO_FACE = (0, 0, 0, 0)
NAME_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,39}$")


def check_name(name: str) -> str:
    """``name`` if it can name a user category (lower-case identifier, not built-in)."""
    if not NAME_PATTERN.match(str(name)):
        raise ValueError(f"a category name is a lower-case identifier ([a-z][a-z0-9_]*, at "
                         f"most 40 characters); got {name!r}")
    if name in CATEGORIES:
        raise ValueError(f"{name!r} is a built-in category; choose another name")
    return str(name)


@dataclasses.dataclass(frozen=True)
class CategoryDefinition:
    """One user category read from its folder.

    Attributes:
      root: the folder.
      name: the category name.
      mode: ``instance`` or ``category``.
      keypoints: (N, 3) on the normalised mesh, schema order.
      schema: the ``KeypointSchema``.
      pairs: left-right pairs (left, right).
      symmetry: ``azimuth_order``, ``left_right``, ``front_back``, ``flip_allowed``.
      version: an int hash of the mesh and the definition (``Family.version``).
      raw: the whole ``category.json``.
    """

    root: Path
    name: str
    mode: str
    keypoints: np.ndarray
    schema: KeypointSchema
    pairs: tuple[tuple[int, int], ...]
    symmetry: dict[str, Any]
    version: int
    raw: dict[str, Any]

    def mesh(self) -> trimesh.Trimesh:
        """The normalised mesh (a fresh copy)."""
        return _load_mesh(str(self.root / MESH_FILE), (self.root / MESH_FILE).stat().st_mtime_ns
                          ).copy()


@functools.lru_cache(maxsize=16)
def _load_mesh(path: str, mtime_ns: int) -> trimesh.Trimesh:
    del mtime_ns  # part of the cache key: a rewritten file is read again
    mesh = trimesh.load(path, force="mesh", process=False)
    return trimesh.Trimesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces),
                           process=False)


def _pairs(values) -> tuple[tuple[int, int], ...]:
    return tuple((int(a), int(b)) for a, b in values)


def make_schema(name: str, names, midpoints, edges, part_groups) -> KeypointSchema:
    """The ``KeypointSchema`` of a user category (no seat or back faces)."""
    n = len(names)
    midpoints, edges = _pairs(midpoints), _pairs(edges)
    if not midpoints or not edges:
        raise ValueError(f"{name}: the schema needs at least one midpoint and one edge")
    for a, b in midpoints:
        if not (0 <= a < n and 0 <= b < n):
            raise ValueError(f"{name}: midpoint ({a}, {b}) outside the {n} keypoints")
    for a, b in edges:
        if not (0 <= a < n + len(midpoints) and 0 <= b < n + len(midpoints)):
            raise ValueError(f"{name}: edge ({a}, {b}) outside the extended keypoints")
    groups = tuple(tuple(int(i) for i in g) for g in part_groups)
    return KeypointSchema(name, tuple(str(s) for s in names), midpoints, edges, NO_FACE,
                          part_groups=groups)


def read_definition(root: str | Path) -> CategoryDefinition:
    """Read and check ``root/category.json``.

    Raises:
      FileNotFoundError: no definition or mesh there.
      ValueError: a malformed definition, naming the file.
    """
    root = Path(root).resolve()
    path = root / DEFINITION_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no {DEFINITION_FILE} in {root}: not a category folder "
                                "(make one with python -m experiments.from_mesh)")
    if not (root / MESH_FILE).is_file():
        raise FileNotFoundError(f"{root} has no {MESH_FILE}")
    try:
        raw = json.loads(path.read_text())
        if raw.get("tool") != TOOL or int(raw.get("format_version", -1)) != FORMAT_VERSION:
            raise ValueError(f"not a format-{FORMAT_VERSION} definition of {TOOL}")
        name = check_name(raw["name"])
        mode = str(raw["mode"])
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}; got {mode!r}")
        kp = raw["keypoints"]
        points = np.asarray(kp["points"], float)
        if points.ndim != 2 or points.shape != (len(kp["names"]), 3):
            raise ValueError(f"keypoints.points must be ({len(kp['names'])}, 3)")
        s = raw["schema"]
        schema = make_schema(name, kp["names"], s["midpoints"], s["edges"], s["part_groups"])
        return CategoryDefinition(root, name, mode, points, schema, _pairs(kp["pairs"]),
                                  dict(raw["symmetry"]), int(raw["version"]), raw)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: {err}") from None


def content_version(mesh_bytes: bytes, payload: dict[str, Any]) -> int:
    """A 31-bit hash of the mesh file and the definition (without its version)."""
    h = hashlib.sha1(mesh_bytes)
    h.update(json.dumps({k: v for k, v in payload.items() if k != "version"},
                        sort_keys=True).encode())
    return int(h.hexdigest()[:7], 16)


def prepare_folder(root: Path, overwrite: bool) -> None:
    """Make ``root`` ready for writing: new or empty, or made by this tool and
    ``overwrite`` (its listed files are deleted); anything else is refused untouched.

    Raises:
      FileExistsError: the folder holds files and is not this tool's, or ``overwrite``
        was not given.
    """
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} is a file, not a folder")
    if not root.exists() or not any(root.iterdir()):
        root.mkdir(parents=True, exist_ok=True)
        return
    manifest = root / MANIFEST_FILE
    try:
        listed = json.loads(manifest.read_text())
        ours = listed.get("tool") == TOOL
    except (OSError, ValueError, AttributeError):
        ours = False
    if not ours:
        raise FileExistsError(f"{root} is not empty and was not made by {TOOL} (no "
                              f"{MANIFEST_FILE} of it): nothing was written; choose a new "
                              "folder")
    if not overwrite:
        raise FileExistsError(f"{root} already holds a category; pass --overwrite to "
                              "replace it (only the files it lists are deleted)")
    for name in listed.get("files", []):
        if "/" not in name and name not in ("", ".", ".."):
            (root / name).unlink(missing_ok=True)
    manifest.unlink(missing_ok=True)


def write_definition(root: Path, mesh: trimesh.Trimesh, payload: dict[str, Any],
                     preview: bytes | None = None) -> CategoryDefinition:
    """Write a prepared folder (``prepare_folder``): mesh, preview, definition, manifest
    (last), each atomically; ``payload`` is ``category.json`` without ``tool``,
    ``format_version`` and ``version``. Returns the definition read back."""
    plain = trimesh.Trimesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces),
                            process=False)
    mesh_bytes = trimesh.exchange.ply.export_ply(plain, encoding="binary")
    payload = {"tool": TOOL, "format_version": FORMAT_VERSION, **payload}
    payload["version"] = content_version(mesh_bytes, payload)
    files = [MESH_FILE, DEFINITION_FILE]
    atomic.write_atomic(root / MESH_FILE, lambda tmp: tmp.write_bytes(mesh_bytes))
    if preview is not None:
        atomic.write_atomic(root / PREVIEW_FILE, lambda tmp: tmp.write_bytes(preview))
        files.append(PREVIEW_FILE)
    atomic.write_text(root / DEFINITION_FILE, json.dumps(payload, indent=1) + "\n")
    atomic.write_text(root / MANIFEST_FILE,
                      json.dumps({"tool": TOOL, "files": files}, indent=1) + "\n")
    return read_definition(root)
