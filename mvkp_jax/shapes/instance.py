"""The built object: mesh, exact sparse keypoints and the parameters that made them."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np
import trimesh

from mvkp_jax.shapes import parts as parts_lib


@dataclasses.dataclass(frozen=True)
class ShapeInstance:
    """One procedural object in the ShapeNet frame (+y up, front +x, "left" +z).

    Attributes:
      category: class name ("chair", "sofa", "table", "bed").
      mesh: the object, centred on its bounding-box centre, bounding-box diagonal 1, with
        per-vertex RGBA colours.
      keypoints: (N, 3) sparse keypoints in the schema order, same frame and scale as mesh.
      params: the sampled parameters (plain Python values) that define the object.
      parts: the individual part meshes (same frame), for connectivity checks.
      absent: sparse keypoint indices with no physical counterpart on this style (a
        backless stool's back corners): they are stored at a nearby surface point and
        always marked not visible.
    """

    category: str
    mesh: trimesh.Trimesh
    keypoints: np.ndarray
    params: dict[str, Any]
    parts: tuple[trimesh.Trimesh, ...]
    absent: tuple[int, ...] = ()

    def keypoint_exists(self) -> np.ndarray:
        """(N,) bool: False for the ``absent`` keypoints."""
        exists = np.ones(len(self.keypoints), bool)
        exists[list(self.absent)] = False
        return exists


def finalize(category: str, parts: Sequence[trimesh.Trimesh], keypoints: np.ndarray,
             params: dict[str, Any], absent: Sequence[int] = ()) -> ShapeInstance:
    """Centre and scale parts and keypoints (K, 3) together to bounding-box diagonal 1."""
    mesh = parts_lib.combine(parts)
    lo, hi = mesh.bounds
    centre, scale = (lo + hi) / 2, 1.0 / float(np.linalg.norm(hi - lo))
    transform = np.diag([scale, scale, scale, 1.0])
    transform[:3, 3] = -centre * scale
    moved = []
    for part in parts:
        part = part.copy()
        part.apply_transform(transform)
        moved.append(part)
    mesh.apply_transform(transform)
    kp = (np.asarray(keypoints, float) - centre) * scale
    return ShapeInstance(category, mesh, kp, dict(params), tuple(moved),
                         tuple(sorted(int(i) for i in absent)))
