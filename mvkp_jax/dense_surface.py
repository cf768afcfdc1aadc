"""Dense surface correspondences between any model of a class and its template (beyond the
paper: ``descriptor.supervision = "dense"``).

The paper supervises descriptors only along skeleton edges (proxy-dense points). The embedded
procedural families give more: every model of a class carries the same sparse keypoints, so
a smooth map between two models is fixed by them. A fixed set of S points is sampled on the
template's surface (``template_surface_points``); for any model, the thin-plate spline that
takes the template's keypoints (and the schema's midpoints) onto the model's carries those
points over, and each is snapped to the model's nearest surface point. Where the snap is
longer than ``SNAP_TOL`` the model has no counterpart there (a pedestal under a four-legged
template's legs, a missing armrest): the point is NaN and never a positive. Point s of every
model is then "the same place" as template point s, and renders give visibility by depth as
for the skeleton points.

Only synthetic data (procedural instances, the embedded or a ShapeNet template) can carry these
points; real-image loaders keep the skeleton supervision.
"""

from __future__ import annotations

import functools

import numpy as np
import trimesh
from scipy.interpolate import RBFInterpolator

from mvkp_jax.keypoints import extend_with_midpoints, get_schema

NUM_SURFACE_POINTS = 256
# Snap distance (object diagonal 1) beyond which a carried-over point has no counterpart.
SNAP_TOL = 0.025
_SEED = 20261215


@functools.cache
def template_surface_points(category: str, num_points: int = NUM_SURFACE_POINTS) -> np.ndarray:
    """(S, 3) points spread evenly over the embedded template's surface (fixed seed)."""
    from mvkp_jax.shapes import template_instance

    mesh = template_instance(category).mesh
    rng = np.random.default_rng(_SEED)
    # Area-weighted samples, then farthest-point thinning: even coverage of legs and seat.
    candidates, _ = trimesh.sample.sample_surface(mesh, 20 * num_points, seed=rng)
    chosen = [int(rng.integers(len(candidates)))]
    dist = np.linalg.norm(candidates - candidates[chosen[0]], axis=1)
    for _ in range(num_points - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(candidates - candidates[chosen[-1]], axis=1))
    return candidates[chosen].astype(np.float64)


@functools.cache
def _template_keypoints(category: str) -> np.ndarray:
    from mvkp_jax.shapes import template_instance

    return np.asarray(template_instance(category).keypoints, np.float64)


def surface_points(category: str, mesh: trimesh.Trimesh, keypoints3d: np.ndarray,
                   num_points: int = NUM_SURFACE_POINTS) -> np.ndarray:
    """The template's surface points carried onto a model: (S, 3), NaN where none.

    Args:
      category: class name.
      mesh: the model (ShapeNet frame, diagonal 1, as ``ShapeInstance.mesh``).
      keypoints3d: (N, 3) its sparse keypoints in schema order.
    """
    schema = get_schema(category)
    src = extend_with_midpoints(schema, _template_keypoints(category))
    dst = extend_with_midpoints(schema, np.asarray(keypoints3d, np.float64))
    warp = RBFInterpolator(src, dst, kernel="thin_plate_spline", degree=1)
    carried = warp(template_surface_points(category, num_points))
    snapped, dist, _ = trimesh.proximity.closest_point(mesh, carried)
    return np.where((dist <= SNAP_TOL)[:, None], snapped, np.nan)
