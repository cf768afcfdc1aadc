"""Mirror symmetry of a surface, measured as ``shapes.symmetry`` measures turns.

The surface is sampled, reflected through a plane through the origin, and each reflected
point's distance to a denser sample of the unreflected surface taken; the surface is
mirror-symmetric when the ``QUANTILE`` of those distances is below ``tolerance`` (a fraction
of the bounding-box diagonal, 1 after normalisation).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import spatial

QUANTILE = 0.99
DEFAULT_TOLERANCE = 0.01


def reflect(points: np.ndarray, normal: np.ndarray, centre: np.ndarray | None = None
            ) -> np.ndarray:
    """Points (P, 3) reflected through the plane through ``centre`` (3,) (default the
    origin) with unit ``normal`` (3,)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    c = np.zeros(3) if centre is None else np.asarray(centre, float)
    p = np.asarray(points, float) - c
    return p - 2.0 * (p @ n)[:, None] * n + c


def mirror_distance(mesh: trimesh.Trimesh, normal: np.ndarray,
                    centre: np.ndarray | None = None, *, num_points: int = 3000,
                    reference_points: int = 40000, seed: int = 0) -> float:
    """The ``QUANTILE`` distance (in bounding-box diagonals) of the surface reflected
    through the plane (``centre``, ``normal``) to the surface itself."""
    if len(mesh.faces) == 0:
        raise ValueError("the mesh has no faces: its symmetry is undefined")
    rng = np.random.default_rng(seed)
    reference, _ = trimesh.sample.sample_surface(mesh, reference_points, seed=rng)
    probe, _ = trimesh.sample.sample_surface(mesh, num_points, seed=rng)
    dist, _ = spatial.cKDTree(reference).query(reflect(probe, normal, centre))
    diagonal = float(np.linalg.norm(np.ptp(mesh.bounds, axis=0)))
    return float(np.quantile(dist, QUANTILE)) / diagonal


def is_mirror_symmetric(mesh: trimesh.Trimesh, normal: np.ndarray,
                        centre: np.ndarray | None = None,
                        tolerance: float = DEFAULT_TOLERANCE) -> bool:
    """Whether reflecting through the plane (``centre``, ``normal``) maps the surface onto
    itself (``mirror_distance`` below ``tolerance``)."""
    return mirror_distance(mesh, normal, centre) < tolerance
