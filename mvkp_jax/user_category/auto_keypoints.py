"""Keypoints chosen on a normalised mesh's surface, and the user's own from a CSV file.

Automatic keypoints are salient vertices: the convex hull's vertices (extremities) and the
*corners* (vertices where at least ``CORNER_EDGES`` sharp edges, dihedral angle above
``SHARP_DEG``, meet), thinned by farthest-point sampling from a seeded first point. On a
left-right symmetric mesh (mirror plane z = 0 of the project frame) only the left half
(z >= 0) is sampled and every point off the plane comes with its mirror image, the nearest
vertex to its reflection, as a left-right pair; points on the plane are their own mirror.
Every keypoint is a mesh vertex, so it lies exactly on the surface.

Names say where a point sits in the box: ``<top|mid|bottom>_<front|centre|back>_<left|
middle|right>`` plus a counter where two share a name; the two points of a pair differ only
in left / right.

The CSV file (``read_keypoints_csv``) has one ``name,x,y,z`` line per keypoint in the mesh's
original frame (a header line ``name,x,y,z`` is allowed, ``#`` starts a comment); its points
are snapped to the nearest surface point once normalised.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import trimesh
from scipy import spatial

SHARP_DEG = 40.0
CORNER_EDGES = 3
PLANE_TOL = 0.01  # bounding-box diagonals: points this near z = 0 are on the mirror plane
MAX_CANDIDATES = 4000
DEFAULT_NUM_KEYPOINTS = 10


@dataclasses.dataclass(frozen=True)
class Keypoints:
    """Keypoints on a normalised mesh.

    Attributes:
      points: (N, 3) project frame.
      names: N unique names.
      pairs: left-right pairs (left index, right index).
    """

    points: np.ndarray
    names: tuple[str, ...]
    pairs: tuple[tuple[int, int], ...]


def salient_vertices(mesh: trimesh.Trimesh) -> np.ndarray:
    """Candidate points (C, 3): hull vertices and corners of ``mesh`` (merged vertices)."""
    merged = mesh.copy()
    merged.merge_vertices()
    verts = np.asarray(merged.vertices, float)
    sharp = merged.face_adjacency_edges[merged.face_adjacency_angles > np.deg2rad(SHARP_DEG)]
    counts = np.bincount(sharp.ravel(), minlength=len(verts))
    corner = counts >= CORNER_EDGES
    hull = np.zeros(len(verts), bool)
    hull_pts = np.asarray(merged.convex_hull.vertices, float)
    _, idx = spatial.cKDTree(verts).query(hull_pts)
    hull[idx] = True
    cand = verts[corner | hull]
    return np.unique(np.round(cand, 9), axis=0)


def _name(point: np.ndarray, half: np.ndarray) -> str:
    x, y, z = point
    vert = "top" if y > half[1] / 3 else "bottom" if y < -half[1] / 3 else "mid"
    fb = "front" if x > half[0] / 3 else "back" if x < -half[0] / 3 else "centre"
    side = "left" if z > PLANE_TOL else "right" if z < -PLANE_TOL else "middle"
    return f"{vert}_{fb}_{side}"


def _unique_names(points: np.ndarray, partner: list[int]) -> tuple[str, ...]:
    """Position names, counters added so that a pair's two names differ only in side."""
    half = np.max(np.abs(points), axis=0) + 1e-12
    base = [_name(p, half) for p in points]
    names = [""] * len(points)
    for i, b in enumerate(base):
        if names[i]:
            continue
        j = partner[i]
        k = 1
        while True:
            suffix = "" if k == 1 else f"_{k}"
            if b + suffix not in names and base[j] + suffix not in names:
                break
            k += 1
        names[i], names[j] = b + suffix, base[j] + suffix
    return tuple(names)


def choose_keypoints(mesh: trimesh.Trimesh, num_keypoints: int = DEFAULT_NUM_KEYPOINTS, *,
                     left_right: bool = False, seed: int = 0) -> Keypoints:
    """Farthest-point keypoints on salient vertices of a normalised ``mesh``.

    Args:
      mesh: project frame, diagonal 1.
      num_keypoints: N (>= 2); with ``left_right`` a pair costs two.
      left_right: whether the mesh is symmetric about z = 0 (``mirror``).
      seed: chooses the first point; the rest follow deterministically.
    """
    if num_keypoints < 2:
        raise ValueError(f"need at least 2 keypoints; got {num_keypoints}")
    rng = np.random.default_rng(seed)
    cand = salient_vertices(mesh)
    if len(cand) < num_keypoints:  # a smooth blob: fall back on surface vertices
        cand = np.unique(np.round(np.asarray(mesh.vertices, float), 9), axis=0)
    if len(cand) > MAX_CANDIDATES:
        cand = cand[np.sort(rng.choice(len(cand), MAX_CANDIDATES, replace=False))]
    vertex_tree = spatial.cKDTree(np.asarray(mesh.vertices, float))
    on_plane = np.abs(cand[:, 2]) <= PLANE_TOL
    eligible = (cand[:, 2] >= -PLANE_TOL) if left_right else np.ones(len(cand), bool)
    chosen: list[np.ndarray] = []
    partner: list[int] = []
    dist = np.full(len(cand), np.inf)
    first = True
    while len(chosen) < num_keypoints:
        room = num_keypoints - len(chosen)
        ok = eligible & (on_plane if left_right and room < 2 else True) & (dist > 1e-9)
        if not ok.any():
            break
        if first:
            i = int(rng.choice(np.flatnonzero(ok)))
            first = False
        else:
            i = int(np.flatnonzero(ok)[np.argmax(dist[ok])])
        new = [cand[i]]
        if left_right and not on_plane[i]:
            mirrored = cand[i] * [1.0, 1.0, -1.0]
            _, v = vertex_tree.query(mirrored)
            new.append(np.asarray(mesh.vertices[v], float))
            partner += [len(chosen) + 1, len(chosen)]
        else:
            partner.append(len(chosen))
        for p in new:
            chosen.append(p)
            dist = np.minimum(dist, np.linalg.norm(cand - p, axis=1))
            if left_right:  # the mirror half counts as covered too
                dist = np.minimum(dist, np.linalg.norm(cand - p * [1, 1, -1], axis=1))
    points = np.asarray(chosen, float)
    pairs = tuple((i, j) if points[i, 2] >= points[j, 2] else (j, i)
                  for i, j in enumerate(partner) if j > i)
    return Keypoints(points, _unique_names(points, partner), pairs)


def read_keypoints_csv(path: str | Path) -> tuple[tuple[str, ...], np.ndarray]:
    """Names and points (N, 3) of a ``name,x,y,z`` file (module docstring).

    Raises:
      ValueError: naming the file and line of a malformed line, a repeated name, or fewer
        than 2 points.
    """
    path = Path(path)
    names, rows = [], []
    with open(path, newline="") as f:
        for lineno, row in enumerate(csv.reader(f), start=1):
            cells = [c.strip() for c in row]
            if not cells or not any(cells) or cells[0].startswith("#"):
                continue
            if lineno == 1 and [c.lower() for c in cells] == ["name", "x", "y", "z"]:
                continue
            try:
                if len(cells) != 4 or not cells[0]:
                    raise ValueError
                xyz = [float(c) for c in cells[1:]]
                if not np.all(np.isfinite(xyz)):
                    raise ValueError
            except ValueError:
                raise ValueError(f"{path}:{lineno}: expected 'name,x,y,z' with finite numbers; "
                                 f"got {','.join(row)!r}") from None
            if cells[0] in names:
                raise ValueError(f"{path}:{lineno}: keypoint name {cells[0]!r} repeated")
            names.append(cells[0])
            rows.append(xyz)
    if len(rows) < 2:
        raise ValueError(f"{path}: need at least 2 keypoints; got {len(rows)}")
    return tuple(names), np.asarray(rows, float)


def snap_to_surface(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest surface points (N, 3) of ``points`` (N, 3) and the distances (N,)."""
    snapped, dist, _ = trimesh.proximity.closest_point(mesh, np.asarray(points, float))
    return np.asarray(snapped, float), np.asarray(dist, float)


def mirror_pairs(points: np.ndarray, tol: float = 0.02) -> tuple[tuple[int, int], ...]:
    """Left-right pairs among ``points`` (N, 3) (project frame): i (z > 0) and j whose
    reflection through z = 0 is each other's nearest point within ``tol``."""
    p = np.asarray(points, float)
    tree = spatial.cKDTree(p)
    dist, nearest = tree.query(p * [1.0, 1.0, -1.0])
    out = []
    for i, (d, j) in enumerate(zip(dist, nearest)):
        if p[i, 2] > PLANE_TOL and d < tol and p[j, 2] < -PLANE_TOL and nearest[j] == i:
            out.append((i, int(j)))
    return tuple(out)
