"""Rotational symmetry of a model about its up axis, and so of its azimuth.

A backless square stool looks the same from the front and from either side: its azimuth
is defined only up to a quarter turn, and a prediction a quarter turn off is as right as
the label (``metrics.symmetric_pose_errors_deg``). ``azimuth_symmetry_order`` finds, from the geometry alone, the largest n in
``ORDERS`` such that turning the model by 360/n degrees about its vertical axis maps its
surface onto itself (``CONTINUOUS``, 0, for a surface of revolution such as a round
pedestal table; 1 for no symmetry). Appearance is ignored: the textures' grain direction is
not a cue that the images at this project's sizes resolve, and real CAD models carry none.

The surface is sampled (``num_points``), turned, and each turned point's distance to a denser
sample of the unturned surface taken; the model is symmetric under the turn when the
``QUANTILE`` of those distances is below ``tolerance`` (a fraction of the bounding-box
diagonal, which ``shapes.instance.finalize`` sets to 1). The quantile rather than the maximum
keeps the sampling's own gaps from counting, while a part as thin as a stretcher bar is still
seen (its points lie a part's width off once turned).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import spatial

from mvkp_jax import geometry
from mvkp_jax.shapes import get_family

CONTINUOUS = geometry.CONTINUOUS_SYMMETRY
ORDERS = (4, 2)
# A turn that divides no n in ORDERS: a surface symmetric under it (and under 1/2 of it) is
# taken as one of revolution.
_IRRATIONAL_TURNS_DEG = (37.0, 143.0)
QUANTILE = 0.99
DEFAULT_TOLERANCE = 0.01


def _turn_about_up(points: np.ndarray, degrees: float, up_axis: int) -> np.ndarray:
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != up_axis]
    out = points.copy()
    out[:, i] = c * points[:, i] - s * points[:, j]
    out[:, j] = s * points[:, i] + c * points[:, j]
    return out


def azimuth_symmetry_order(mesh: trimesh.Trimesh, *, up_axis: int = 1,
                           tolerance: float = DEFAULT_TOLERANCE, num_points: int = 3000,
                           reference_points: int = 40000, seed: int = 0) -> int:
    """The order n of ``mesh``'s rotational symmetry about its up axis through the origin.

    Args:
      mesh: a model centred on its vertical axis (``shapes.instance.finalize`` centres the
        bounding box), scaled to bounding-box diagonal about 1.
      up_axis: 1 for the ShapeNet frame (y up) of ``mvkp_jax.shapes``.
      tolerance: distance (bounding-box diagonals) below which the turned surface counts as
        the same.
    Returns:
      ``CONTINUOUS`` (0), 4, 2 or 1 (none).
    """
    if len(mesh.faces) == 0:
        raise ValueError("the mesh has no faces: its symmetry is undefined")
    rng = np.random.default_rng(seed)
    reference, _ = trimesh.sample.sample_surface(mesh, reference_points, seed=rng)
    probe, _ = trimesh.sample.sample_surface(mesh, num_points, seed=rng)
    tree = spatial.cKDTree(reference)

    def invariant(degrees: float) -> bool:
        dist, _ = tree.query(_turn_about_up(probe, degrees, up_axis))
        return float(np.quantile(dist, QUANTILE)) < tolerance

    if all(invariant(d) for d in _IRRATIONAL_TURNS_DEG):
        return CONTINUOUS
    for n in ORDERS:
        if all(invariant(360.0 * k / n) for k in range(1, n)):
            return n
    return 1


def instance_symmetry_orders(category: str, instance_params: list[dict],
                             instances: np.ndarray) -> np.ndarray:
    """Each image's model's ``azimuth_symmetry_order``, for images (B,) of the procedural
    ``instance_params`` (a synthetic set's ``meta.json``) by instance index; each model is
    built and measured once."""
    family = get_family(category)
    instances = np.asarray(instances, np.int64)
    if instances.size and (instances.min() < 0 or instances.max() >= len(instance_params)):
        raise ValueError(f"instance ids in [{instances.min()}, {instances.max()}] but the set "
                         f"has {len(instance_params)} instances")
    unique, inverse = np.unique(instances, return_inverse=True)
    orders = np.array([azimuth_symmetry_order(family.build(dict(instance_params[i])).mesh)
                       for i in unique], np.int64)
    return orders[inverse].reshape(instances.shape)
