"""From a mesh file to a category folder: the steps of ``experiments.from_mesh``.

Load (any file trimesh reads; a scene is flattened with its transforms), fix the frame
(``frame``: given axes, or the guess), normalise, measure the symmetry (``mirror`` for the
left-right and front-back planes, ``shapes.symmetry.azimuth_symmetry_order`` about the up
axis), take the keypoints (the user's CSV, snapped to the surface, or ``auto_keypoints``),
build the skeleton and part groups (``skeleton``), draw ``frame.png`` and write the folder
(``definition``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import trimesh

from mvkp_jax.shapes.symmetry import azimuth_symmetry_order
from mvkp_jax.user_category import auto_keypoints, definition, frame, mirror, skeleton

# A CSV keypoint farther than this (bounding-box diagonals) from the surface is a mistake
# (another frame or unit), not a point to snap.
MAX_SNAP = 0.05
MIN_GAP = 1e-4  # bounding-box diagonals between two keypoints


@dataclasses.dataclass(frozen=True)
class Created:
    """What ``create_category`` made: the definition and the frame it used."""

    definition: definition.CategoryDefinition
    guess: frame.FrameGuess | None
    max_snap: float


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """A mesh file as one triangle mesh (geometry only).

    Raises:
      FileNotFoundError, ValueError: a missing file, or one without triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # trimesh raises many kinds for a file it cannot parse
        raise ValueError(f"{path}: trimesh cannot read it ({err})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{path}: no triangles in it")
    mesh = trimesh.Trimesh(np.asarray(loaded.vertices, float), np.asarray(loaded.faces),
                           process=True)
    if not np.all(np.isfinite(mesh.vertices)) or mesh.area <= 0:
        raise ValueError(f"{path}: the mesh has non-finite vertices or no area")
    return mesh


def resolve_frame(mesh: trimesh.Trimesh, up: str | None, front: str | None
                  ) -> tuple[np.ndarray, np.ndarray, frame.FrameGuess | None]:
    """(up, front, guess): the given axes, or ``frame.guess_frame``'s where not given."""
    if up and front:
        return frame.parse_axis(up), frame.parse_axis(front), None
    if front and not up:
        raise ValueError("--front needs --up too (or give neither and let the tool guess)")
    guess = frame.guess_frame(mesh, up=frame.parse_axis(up) if up else None)
    return guess.up, guess.front, guess


def create_category(mesh_path: str | Path, name: str, out_dir: str | Path, *,
                    up: str | None = None, front: str | None = None,
                    keypoints_csv: str | Path | None = None, mode: str = "instance",
                    num_keypoints: int = auto_keypoints.DEFAULT_NUM_KEYPOINTS, seed: int = 0,
                    overwrite: bool = False, preview: bool = True) -> Created:
    """Make the category folder ``out_dir`` for ``name`` from one mesh file.

    Raises:
      ValueError: a bad name, mode, axis, mesh or CSV file.
      FileExistsError: ``out_dir`` is not empty and not this tool's, or is and
        ``overwrite`` is False (checked before any work).
    """
    definition.check_name(name)
    if mode not in definition.MODES:
        raise ValueError(f"mode must be one of {definition.MODES}; got {mode!r}")
    out = Path(out_dir)
    _check_out(out, overwrite)
    source = load_mesh(mesh_path)
    up_v, front_v, guess = resolve_frame(source, up, front)
    norm = frame.normalisation(source, up_v, front_v)
    mesh = frame.normalise(source, norm)
    left_right = mirror.is_mirror_symmetric(mesh, np.array([0.0, 0.0, 1.0]))
    front_back = mirror.is_mirror_symmetric(mesh, np.array([1.0, 0.0, 0.0]))
    order = azimuth_symmetry_order(mesh, up_axis=1)
    max_snap = 0.0
    if keypoints_csv is not None:
        names, raw = auto_keypoints.read_keypoints_csv(keypoints_csv)
        points, dist = auto_keypoints.snap_to_surface(mesh, norm.apply(raw))
        max_snap = float(dist.max())
        if max_snap > MAX_SNAP:
            worst = names[int(np.argmax(dist))]
            raise ValueError(f"{keypoints_csv}: keypoint {worst!r} lies {max_snap:.3f} "
                             f"diagonals off the surface (limit {MAX_SNAP}): is it in the "
                             "mesh file's own frame and units?")
        gaps = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points))
        if gaps.min() < MIN_GAP:  # the warp's spline needs distinct centres
            i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
            raise ValueError(f"{keypoints_csv}: keypoints {names[i]!r} and {names[j]!r} "
                             "coincide on the surface")
        pairs = auto_keypoints.mirror_pairs(points) if left_right else ()
        kp = auto_keypoints.Keypoints(points, names, pairs)
        kp_source = {"source": "csv", "file": Path(keypoints_csv).name}
    else:
        kp = auto_keypoints.choose_keypoints(mesh, num_keypoints, left_right=left_right,
                                             seed=seed)
        kp_source = {"source": "auto", "seed": int(seed)}
    midpoints, edges = skeleton.skeleton(mesh, kp.points)
    groups = skeleton.part_groups(kp.points, left_right=left_right, front_back=front_back,
                                  order=order)
    payload = {
        "name": name, "mode": mode, "mesh": definition.MESH_FILE,
        "source": {"file": Path(mesh_path).name},
        "frame": {"up": frame.axis_name(up_v) or up_v.tolist(),
                  "front": frame.axis_name(front_v) or front_v.tolist(),
                  "guessed": guess is not None, "to_project_frame": norm.matrix().tolist()},
        "keypoints": {**kp_source, "names": list(kp.names), "points": kp.points.tolist(),
                      "pairs": [list(p) for p in kp.pairs]},
        "schema": {"midpoints": [list(p) for p in midpoints], "edges": [list(e) for e in edges],
                   "part_groups": [list(g) for g in groups]},
        "symmetry": {"azimuth_order": int(order), "left_right": bool(left_right),
                     "front_back": bool(front_back), "flip_allowed": bool(left_right)},
    }
    png = None
    if preview:
        from mvkp_jax.user_category.preview import preview_png

        png = preview_png(mesh, kp.points)
    definition.prepare_folder(out, overwrite)
    made = definition.write_definition(out, mesh, payload, png)
    return Created(made, guess, max_snap)


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuse an output folder before any work (``definition.prepare_folder``'s rules)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        manifest = out / definition.MANIFEST_FILE
        if not out.is_dir() or not manifest.is_file():
            raise FileExistsError(f"{out} is not empty and was not made by {definition.TOOL}: "
                                  "nothing was written; choose a new folder")
        if not overwrite:
            raise FileExistsError(f"{out} already holds a category; pass --overwrite to "
                                  "replace it (only the files it lists are deleted)")
