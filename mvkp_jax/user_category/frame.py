"""A user mesh's up and front axes, and its normalisation into the project's frame.

The project's object frame (``geometry``, ``shapes``): +y up, the front toward +x, "left"
toward +z (= front x up), the bounding-box centre at the origin, bounding-box diagonal 1.

When the user does not state the axes, ``guess_frame`` applies this rule:

1. Candidate axes: the mesh's own coordinate axes when it is axis-aligned (its bounding box
   is at most ``AXIS_ALIGNED_SLACK`` larger in volume than the minimum-volume oriented box),
   else the oriented box's axes.
2. Mirror planes: a candidate axis is a mirror normal when reflecting the surface through
   the plane through the box centre normal to it maps it onto itself (``mirror``).
3. Up (file conventions, then gravity): for an axis-aligned mesh, +y or +z (the OBJ/glTF
   and the CAD/PLY/STL conventions); for any other, the six signed box axes. Mirror normals
   are left out (the up axis lies in every mirror plane), unless that leaves none. Of the
   rest, the one whose opposite side gives the largest *stable support* wins: the area of
   the convex polygon of the hull points within ``SUPPORT_BAND`` of the lowest level,
   counted only when the surface's area centroid projects inside it (the object would
   stand). Supports within ``TIE`` of the best are tied; the tie goes by ``UP_PRIORITY``
   (+y, +z, +x, then the negative ones) for an axis-aligned mesh, and to the side that
   holds the centroid higher otherwise (a table on its feet rather than on its top).
4. Left-right: of the two horizontal axes, the one that is a mirror normal when exactly
   one is; otherwise the longer one (a sofa's or a table's length runs left-right).
5. Front: the other horizontal axis, pointing away from the side where the surface's area
   centroid lies (backrests, headboards and monitor stands weigh the back down); when the
   centroid is within ``FRONT_DEADBAND`` of the centre, the axis's positive direction.

The rule is a guess: ``experiments.from_mesh`` draws its result (``frame.png``) for a look,
and ``--up``/``--front`` override it. A chair whose backrest is flush with its back legs
given in a rotated (not axis-aligned) frame can rest as stably on its back as on its
feet, and may need ``--up``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy import spatial

from mvkp_jax.user_category import mirror

AXIS_ALIGNED_SLACK = 1.05
SUPPORT_BAND = 0.02  # bounding-box diagonals
TIE = 0.10  # relative support area
FRONT_DEADBAND = 0.01  # bounding-box diagonals
UP_PRIORITY = ("+y", "+z", "+x", "-y", "-z", "-x")
_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def parse_axis(text: str) -> np.ndarray:
    """'+y', '-z', 'x' (= '+x') -> the unit vector (3,) in the mesh's own frame."""
    t = str(text).strip().lower()
    sign = -1.0 if t.startswith("-") else 1.0
    name = t.lstrip("+-")
    if name not in _AXIS_INDEX or len(t) - len(name) > 1:
        raise ValueError(f"an axis is one of +x, -x, +y, -y, +z, -z; got {text!r}")
    v = np.zeros(3)
    v[_AXIS_INDEX[name]] = sign
    return v


def axis_name(vector: np.ndarray, tol: float = 1e-6) -> str | None:
    """The signed coordinate axis name of a unit vector (3,), or None if it is not one."""
    v = np.asarray(vector, float)
    k = int(np.argmax(np.abs(v)))
    if abs(abs(v[k]) - 1.0) > tol:
        return None
    return ("+" if v[k] > 0 else "-") + "xyz"[k]


def rotation_from_axes(up: np.ndarray, front: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) taking mesh-frame vectors to the project frame: rows front, up,
    left = front x up (``R @ up = +y``, ``R @ front = +x``)."""
    u = np.asarray(up, float) / np.linalg.norm(up)
    f = np.asarray(front, float) / np.linalg.norm(front)
    if abs(float(u @ f)) > 1e-6:
        raise ValueError(f"up {u.tolist()} and front {f.tolist()} must be perpendicular")
    return np.stack([f, u, np.cross(f, u)])


@dataclasses.dataclass(frozen=True)
class Normalisation:
    """Mesh frame -> project frame: ``p' = scale * (R @ p - centre)``.

    Attributes:
      rotation: (3, 3) ``rotation_from_axes``.
      centre: (3,) the bounding-box centre of the rotated mesh.
      scale: 1 / the bounding-box diagonal.
    """

    rotation: np.ndarray
    centre: np.ndarray
    scale: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Mesh-frame points (P, 3) -> project-frame points (P, 3)."""
        p = np.asarray(points, float)
        return self.scale * (p @ self.rotation.T - self.centre)

    def matrix(self) -> np.ndarray:
        """The same as a (4, 4) homogeneous transform."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = -self.scale * self.centre
        return m


def normalisation(mesh: trimesh.Trimesh, up: np.ndarray, front: np.ndarray) -> Normalisation:
    """The ``Normalisation`` of ``mesh`` whose up and front axes (mesh frame) are given."""
    r = rotation_from_axes(up, front)
    v = np.asarray(mesh.vertices, float) @ r.T
    lo, hi = v.min(axis=0), v.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo))
    if not np.isfinite(diagonal) or diagonal <= 0:
        raise ValueError("the mesh has no extent: nothing to normalise")
    return Normalisation(r, (lo + hi) / 2, 1.0 / diagonal)


def normalise(mesh: trimesh.Trimesh, norm: Normalisation) -> trimesh.Trimesh:
    """A copy of ``mesh`` in the project frame (diagonal 1, centred)."""
    out = mesh.copy()
    out.apply_transform(norm.matrix())
    return out


@dataclasses.dataclass(frozen=True)
class FrameGuess:
    """What ``guess_frame`` decided, and why (for the user's check).

    Attributes:
      up, front: unit vectors (3,) in the mesh's own frame.
      axes: (3, 3) rows: the candidate axes used (the mesh's own or the oriented box's).
      axis_aligned: whether the mesh's own axes were used.
      mirror_normals: (3,) bool, per candidate axis.
      supports: signed axis label -> stable support area (0: would tip over).
    """

    up: np.ndarray
    front: np.ndarray
    axes: np.ndarray
    axis_aligned: bool
    mirror_normals: tuple[bool, ...]
    supports: dict[str, float]


def _area_centroid(mesh: trimesh.Trimesh) -> np.ndarray:
    area = np.asarray(mesh.area_faces, float)
    return (np.asarray(mesh.triangles_center) * area[:, None]).sum(0) / max(area.sum(), 1e-12)


def _plane_basis(d: np.ndarray) -> np.ndarray:
    """Two unit vectors (2, 3) spanning the plane normal to ``d``."""
    a = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(d, e1)])


def stable_support(hull_points: np.ndarray, centroid: np.ndarray, down: np.ndarray,
                   band: float) -> float:
    """Area of the support polygon on the side ``down`` (3,), 0 when ``centroid`` (3,) does
    not project inside it; ``hull_points`` (P, 3), ``band`` in the points' units."""
    h = hull_points @ down
    low = hull_points[h >= h.max() - band]
    basis = _plane_basis(down)
    flat = low @ basis.T
    if len(flat) < 3:
        return 0.0
    try:
        poly = spatial.ConvexHull(flat)
    except spatial.QhullError:  # collinear: a knife edge
        return 0.0
    c = basis @ centroid
    inside = np.all(poly.equations[:, :2] @ c + poly.equations[:, 2] <= 1e-9)
    return float(poly.volume) if inside else 0.0


def candidate_axes(mesh: trimesh.Trimesh) -> tuple[np.ndarray, bool]:
    """The candidate axes (3, 3) (rows, a right-handed frame) and whether they are the
    mesh's own."""
    own = float(np.prod(np.ptp(mesh.vertices, axis=0)))
    to_obb, extents = trimesh.bounds.oriented_bounds(mesh)
    if own <= AXIS_ALIGNED_SLACK * float(np.prod(extents)):
        return np.eye(3), True
    rows = np.asarray(to_obb[:3, :3], float)  # rows: the box axes in the mesh frame
    # Each row's largest component positive, so that "+" keeps the file's sense.
    rows *= np.sign(rows[np.arange(3), np.argmax(np.abs(rows), axis=1)])[:, None]
    if np.linalg.det(rows) < 0:
        rows[2] *= -1
    return rows, False


def guess_frame(mesh: trimesh.Trimesh, up: np.ndarray | None = None) -> FrameGuess:
    """Guess ``mesh``'s up and front axes by the module's rule; with ``up`` (a signed
    coordinate axis (3,) of the mesh), only the front (steps 4 and 5, the mesh's own axes)."""
    if up is None:
        axes, aligned = candidate_axes(mesh)
    else:
        axes, aligned = np.eye(3), True
        if axis_name(up) is None:
            raise ValueError(f"up must be a coordinate axis; got {np.asarray(up).tolist()}")
    diagonal = float(np.linalg.norm(np.ptp(mesh.bounds, axis=0)))
    # Mirror planes through the centre of the box along the candidate axes.
    local = np.asarray(mesh.vertices) @ axes.T
    box_centre = axes.T @ ((local.min(0) + local.max(0)) / 2)
    normals = tuple(mirror.is_mirror_symmetric(mesh, a, box_centre) for a in axes)
    hull = np.asarray(mesh.convex_hull.vertices, float)
    centroid = _area_centroid(mesh)
    labels = {}
    for k in range(3):
        for sign, s in ((1.0, "+"), (-1.0, "-")):
            labels[s + "xyz"[k]] = sign * axes[k]
    if up is None:
        conventional = ("+y", "+z") if aligned else UP_PRIORITY
        allowed = [n for n in conventional if not normals[_AXIS_INDEX[n[1]]]]
        if not allowed:  # every conventional axis is a mirror normal: gravity alone
            allowed = [n for n in UP_PRIORITY
                       if all(normals) or not normals[_AXIS_INDEX[n[1]]]]
        supports = {n: stable_support(hull, centroid, -labels[n], SUPPORT_BAND * diagonal)
                    for n in allowed}
        best = max(supports.values())
        tied = [n for n in UP_PRIORITY if n in supports and supports[n] >= (1 - TIE) * best]
        if aligned:
            up_name = tied[0]
        else:  # no file convention to go by: the higher centroid (a table on its feet)
            lift = {n: float((centroid - box_centre) @ labels[n]) / diagonal for n in tied}
            up_name = max(tied, key=lambda n: (round(lift[n], 2), -tied.index(n)))
    else:
        up_name, supports = str(axis_name(up)), {}
    up = labels[up_name]
    horizontal = [k for k in range(3) if k != _AXIS_INDEX[up_name[1]]]
    extent = np.ptp(local, axis=0)
    mirrored = [k for k in horizontal if normals[k]]
    if len(mirrored) == 1:
        left_right = mirrored[0]
    else:
        left_right = max(horizontal, key=lambda k: (extent[k], -k))
    front_k = next(k for k in horizontal if k != left_right)
    offset = float((centroid - box_centre) @ axes[front_k]) / diagonal
    front = axes[front_k] * (-np.sign(offset) if abs(offset) > FRONT_DEADBAND else 1.0)
    return FrameGuess(up, front, axes, aligned, normals, supports)
