"""Mesh primitives for the procedural furniture families.

Every builder returns a ``trimesh.Trimesh`` in the family's working units with one RGBA
colour per vertex. Flat parts (boxes, prisms, legs) get unmerged vertices so that their
vertex normals equal the face normals: a renderer that smooths normals still shows sharp
edges. Cushions keep shared vertices so that they shade as soft, rounded volumes.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import trimesh
from numpy.typing import ArrayLike

Color = Sequence[float]


def _finish(mesh: trimesh.Trimesh, color: Color, flat: bool, rng: np.random.Generator | None,
            ) -> trimesh.Trimesh:
    """Attach ``color`` (RGBA in [0, 1]) per vertex, with optional per-part shade jitter."""
    if flat:
        mesh = trimesh.Trimesh(mesh.vertices[mesh.faces].reshape(-1, 3),
                               np.arange(3 * len(mesh.faces)).reshape(-1, 3), process=False)
    rgba = np.asarray(color, dtype=np.float64).copy()
    if rng is not None:
        # Pieces cut from the same material still differ a little in tone.
        rgba[:3] = np.clip(rgba[:3] * rng.uniform(0.93, 1.07), 0.0, 1.0)
    rgba = np.tile(rgba, (len(mesh.vertices), 1))
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=(rgba * 255).astype(np.uint8))
    return mesh


def box(lo: ArrayLike, hi: ArrayLike, color: Color,
        rng: np.random.Generator | None = None) -> trimesh.Trimesh:
    """Axis-aligned box spanning corners ``lo`` (3,) to ``hi`` (3,)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if np.any(hi <= lo):
        raise ValueError(f"box needs hi > lo on every axis; got lo={lo}, hi={hi}")
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation((lo + hi) / 2)
    return _finish(mesh, color, True, rng)


def rounded_point(lo: ArrayLike, hi: ArrayLike, radius: float, points: ArrayLike) -> np.ndarray:
    """Map points on the surface of box [lo, hi] onto the rounded box of edge ``radius``.

    The rounded box is the Minkowski sum of the box shrunk by ``radius`` with a ball, so a
    box-surface point p maps to q + radius * (p - q) / |p - q|, q = p clamped to the core.

    Args:
      points: (..., 3) points on the box surface (e.g. its corners).
    Returns:
      (..., 3) points on the rounded surface.
    """
    lo, hi, p = np.asarray(lo, float), np.asarray(hi, float), np.asarray(points, float)
    q = np.clip(p, lo + radius, hi - radius)
    d = p - q
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return q + radius * d / np.maximum(n, 1e-12)


def rounded_box(lo: ArrayLike, hi: ArrayLike, radius: float, color: Color,
                subdivisions: int = 3) -> trimesh.Trimesh:
    """Box [lo, hi] with edges rounded by ``radius`` (cushions, mattresses, upholstery)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    half = (hi - lo) / 2
    if not 0 < radius < half.min():
        raise ValueError(f"radius must be in (0, {half.min():.4g}) for extents {hi - lo}; "
                         f"got {radius}")
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation((lo + hi) / 2)
    for _ in range(subdivisions):
        mesh = mesh.subdivide()
    # Bunch vertices towards the edges so that the rounding has enough samples.
    c = (lo + hi) / 2
    u = (mesh.vertices - c) / half
    u = np.sign(u) * np.abs(u) ** 0.5
    mesh = trimesh.Trimesh(c + u * half, mesh.faces, process=False)
    mesh.vertices = rounded_point(lo, hi, radius, mesh.vertices)
    return _finish(mesh, color, False, None)


def _align(mesh: trimesh.Trimesh, p0: np.ndarray, p1: np.ndarray) -> trimesh.Trimesh:
    """Move a unit-height z-aligned mesh (z in [0, 1]) onto the segment p0 -> p1."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    mesh.vertices[:, 2] *= length
    rot = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / length)
    mesh.apply_transform(rot)
    mesh.apply_translation(p0)
    return mesh


def leg(p_bottom: ArrayLike, p_top: ArrayLike, r_bottom: float, r_top: float, color: Color,
        square: bool = False, rng: np.random.Generator | None = None,
        sections: int = 16) -> trimesh.Trimesh:
    """Round or square (possibly tapered) leg from ``p_bottom`` (3,) to ``p_top`` (3,).

    The bottom cap is centred on ``p_bottom``. A square leg keeps its faces parallel to
    the x and z axes when the segment is vertical.
    """
    p0, p1 = np.asarray(p_bottom, float), np.asarray(p_top, float)
    if np.linalg.norm(p1 - p0) < 1e-9:
        raise ValueError("leg endpoints p_bottom and p_top coincide")
    n = 4 if square else sections
    cyl = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=n)
    cyl.apply_translation([0, 0, 0.5])
    v = cyl.vertices
    if square:
        # Rotate the 4-gon by 45 degrees and scale so the half-width equals the radius.
        ang = np.pi / 4
        v[:, :2] = v[:, :2] @ np.array([[np.cos(ang), np.sin(ang)],
                                        [-np.sin(ang), np.cos(ang)]]) * np.sqrt(2)
    v[:, :2] *= (r_bottom + (r_top - r_bottom) * v[:, 2])[:, None]
    mesh = trimesh.Trimesh(v, cyl.faces, process=False)
    return _finish(_align(mesh, p0, p1), color, True, rng)


def cylinder(p0: ArrayLike, p1: ArrayLike, radius: float, color: Color,
             sections: int = 24, rng: np.random.Generator | None = None) -> trimesh.Trimesh:
    """Round rod/disk of ``radius`` between points ``p0`` and ``p1`` (3,)."""
    return leg(p0, p1, radius, radius, color, square=False, rng=rng, sections=sections)


def elliptic_slab(center: ArrayLike, radius_x: float, radius_z: float, y_lo: float,
                  y_hi: float, color: Color, sections: int = 48,
                  rng: np.random.Generator | None = None) -> trimesh.Trimesh:
    """Vertical elliptic cylinder (round/oval table top): rim x^2/rx^2 + z^2/rz^2 = 1.

    ``sections`` is a multiple of 8 so that the rim has vertices at 45 degrees, where the
    table's corner keypoints sit.
    """
    if sections % 8:
        raise ValueError(f"sections must be a multiple of 8; got {sections}")
    c = np.asarray(center, float)
    p0 = np.array([c[0], y_lo, c[2]])
    mesh = leg(p0, p0 + [0, y_hi - y_lo, 0], 1.0, 1.0, color, sections=sections, rng=rng)
    mesh.vertices[:, 0] = c[0] + (mesh.vertices[:, 0] - c[0]) * radius_x
    mesh.vertices[:, 2] = c[2] + (mesh.vertices[:, 2] - c[2]) * radius_z
    return mesh


def prism_x(polygon_yz: ArrayLike, x_lo: float, x_hi: float, color: Color,
            rng: np.random.Generator | None = None) -> trimesh.Trimesh:
    """Extrude a convex polygon in the (z, y) plane along x (shaped head/back boards).

    Args:
      polygon_yz: (P, 2) convex polygon vertices as (z, y), in order.
    """
    poly = np.asarray(polygon_yz, float)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise ValueError(f"polygon_yz must be (P >= 3, 2); got {poly.shape}")
    p = len(poly)
    centroid = poly.mean(axis=0)
    ring = np.concatenate([poly, centroid[None]])
    verts = np.concatenate([
        np.stack([np.full(p + 1, x_lo), ring[:, 1], ring[:, 0]], -1),
        np.stack([np.full(p + 1, x_hi), ring[:, 1], ring[:, 0]], -1)])
    faces = []
    for i in range(p):
        j = (i + 1) % p
        faces += [[p, j, i], [p + 1 + p, p + 1 + i, p + 1 + j],
                  [i, j, p + 1 + j], [i, p + 1 + j, p + 1 + i]]
    mesh = trimesh.Trimesh(verts, np.array(faces), process=False)
    mesh.fix_normals()
    return _finish(mesh, color, True, rng)


def arch_polygon(z_half: float, y_lo: float, y_side: float, y_peak: float,
                 samples: int = 17) -> np.ndarray:
    """Convex board outline: straight sides up to ``y_side``, an arc up to ``y_peak``.

    Returns:
      (P, 2) polygon as (z, y), counter-clockwise; its top corners are (+-z_half, y_side).
    """
    z = np.linspace(z_half, -z_half, samples)
    y = y_side + (y_peak - y_side) * (1 - (z / z_half) ** 2)
    top = np.stack([z, y], -1)
    return np.concatenate([[[-z_half, y_lo], [z_half, y_lo]], top])


def combine(parts: Sequence[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Concatenate parts (no vertex merging, colours kept)."""
    if not parts:
        raise ValueError("combine needs at least one part")
    return trimesh.util.concatenate(list(parts))
