"""Procedural surface appearance: one material per part, with its own texture coordinates.

Every part of a ``ShapeInstance`` gets a ``PartAppearance``: a material kind (wood, fabric,
leather, metal, paint), a base colour, PBR gloss (metallic, roughness: specular
highlights in the renderer) and a texture frame: an origin and the part's principal
axes, so that the texture coordinates of a surface point p are ``frame.coords(p)`` (3,),
the first along the part's longest extent (wood grain runs along a leg). The texture is
a solid (3-D) procedural texture evaluated at the rendered surface points, so it needs no
UV unwrapping and has no seams; ``albedo_factor`` gives the per-point RGB factor that
multiplies the shaded base colour.

The material kind of a part follows from how the family coloured it (upholstery is built
smooth, wood is brown and saturated, metal grey); ``sample_appearance`` then changes the
material of some part groups (per-part material changes). The ``shifted`` appearance, for
the appearance-shift test split, uses texture kinds never used otherwise (marble on hard
parts, plaid on upholstery).
"""

from __future__ import annotations

import colorsys
import dataclasses
from typing import Sequence

import numpy as np
import trimesh

from mvkp_jax.shapes import materials

KINDS = ("wood", "fabric", "leather", "metal", "paint")
SHIFTED_KINDS = ("marble", "plaid")  # only in the appearance-shift split
_HARD, _SOFT = ("wood", "metal", "paint"), ("fabric", "leather")
# (metallic, roughness) ranges per kind.
_GLOSS = {"wood": ((0.0, 0.0), (0.45, 0.85)), "fabric": ((0.0, 0.0), (0.85, 1.0)),
          "leather": ((0.0, 0.05), (0.35, 0.6)), "metal": ((0.5, 0.9), (0.15, 0.45)),
          "paint": ((0.0, 0.1), (0.2, 0.7)), "marble": ((0.0, 0.0), (0.1, 0.3)),
          "plaid": ((0.0, 0.0), (0.9, 1.0))}
_NOISE_SIZE = 16


@dataclasses.dataclass(frozen=True)
class PartAppearance:
    """One part's material.

    Attributes:
      kind: in ``KINDS + SHIFTED_KINDS``.
      color: (3,) base RGB in [0, 1].
      metallic, roughness: PBR gloss in [0, 1].
      origin: (3,) texture-frame origin; axes: (3, 3) orthonormal rows, longest extent
        first (object frame).
      scale: feature frequency (cycles per unit of the object's diagonal).
      noise: (16, 16, 16) float32 lattice of the part's value noise.
      tint: (3,) second colour factor of the pattern (rings, veins, checks).
    """

    kind: str
    color: np.ndarray
    metallic: float
    roughness: float
    origin: np.ndarray
    axes: np.ndarray
    scale: float
    noise: np.ndarray
    tint: np.ndarray

    def coords(self, points: np.ndarray) -> np.ndarray:
        """Texture coordinates (P, 3) of object-frame points (P, 3) on this part."""
        return (np.asarray(points, float) - self.origin) @ self.axes.T


def part_frame(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and principal axes (3, 3) (rows, decreasing extent) of a part."""
    v = np.asarray(mesh.vertices, float)
    origin = v.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((v - origin).T))
    axes = vecs[:, ::-1].T  # rows by decreasing variance
    return origin, axes * np.where(np.linalg.det(axes) < 0, -1.0, 1.0)


def guess_kind(mesh: trimesh.Trimesh) -> str:
    """The material a family's part stands for, from its build (smooth = upholstered) and
    base colour (``materials.random_color`` ranges)."""
    rgb = np.asarray(mesh.visual.vertex_colors, float)[:, :3].mean(axis=0) / 255.0
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    if len(mesh.vertices) < 3 * len(mesh.faces):  # shared vertices: cushions, upholstery
        return "leather" if h <= 0.1 and s >= 0.3 and v <= 0.55 else "fabric"
    if s < 0.1:
        return "metal" if 0.3 <= v <= 0.9 else "paint"
    if 0.04 <= h <= 0.12 and s >= 0.33:
        return "wood"
    return "paint"


def _gloss(rng: np.random.Generator, kind: str) -> tuple[float, float]:
    (m0, m1), (r0, r1) = _GLOSS[kind]
    return float(rng.uniform(m0, m1)), float(rng.uniform(r0, r1))


def _make(rng: np.random.Generator, kind: str, color: np.ndarray, gloss: tuple[float, float],
          mesh: trimesh.Trimesh) -> PartAppearance:
    origin, axes = part_frame(mesh)
    scale = {"wood": rng.uniform(25, 70), "fabric": rng.uniform(6, 16),
             "leather": rng.uniform(10, 30), "metal": rng.uniform(2, 5),
             "paint": rng.uniform(6, 14), "marble": rng.uniform(2, 6),
             "plaid": rng.uniform(5, 12)}[kind]
    if kind == "plaid":
        tint = materials.random_color(rng, "paint")[:3]
    elif kind == "marble":
        tint = np.full(3, rng.uniform(0.15, 0.45))
    else:
        tint = np.array([0.75, 0.62, 0.5]) if kind == "wood" else np.full(3, 0.85)
    return PartAppearance(kind, np.asarray(color, float)[:3], *gloss, origin, axes, float(scale),
                          rng.random((_NOISE_SIZE,) * 3, dtype=np.float32), tint)


def sample_appearance(rng: np.random.Generator, parts: Sequence[trimesh.Trimesh],
                      shifted: bool = False, change_prob: float = 0.15
                      ) -> list[PartAppearance]:
    """Materials for ``parts`` (one per part; parts of one colour share kind, colour and
    gloss, each has its own texture frame and pattern).

    Args:
      shifted: use the held-out ``SHIFTED_KINDS`` (marble on hard parts, plaid on soft
        ones) with new colours: the appearance-shift split.
      change_prob: chance that a part group changes to another material (and colour).
    """
    groups: dict[tuple, tuple[str, np.ndarray, tuple[float, float]]] = {}
    out = []
    for mesh in parts:
        rgb = np.asarray(mesh.visual.vertex_colors, float)[:, :3].mean(axis=0) / 255.0
        key = tuple(np.round(rgb * 6).astype(int))
        if key not in groups:
            kind, color = guess_kind(mesh), rgb
            soft = kind in _SOFT
            if shifted:
                kind = "plaid" if soft else "marble"
                color = (materials.random_color(rng, "fabric")[:3] if soft
                         else np.full(3, rng.uniform(0.75, 0.95)) * [1, 0.98, 0.95])
            elif rng.random() < change_prob:
                kind = str(rng.choice(_SOFT if soft else _HARD))
                color = materials.random_color(rng, kind)[:3]
            groups[key] = (kind, color, _gloss(rng, kind))
        kind, color, gloss = groups[key]
        out.append(_make(rng, kind, color, gloss, mesh))
    return out


def _value_noise(table: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Smooth periodic value noise in [0, 1] at points t (P, 3) (lattice units)."""
    n = table.shape[0]
    f = np.floor(t)
    w = t - f
    w = w * w * (3 - 2 * w)
    i0 = f.astype(np.int64) % n
    i1 = (i0 + 1) % n
    out = np.zeros(len(t), np.float64)
    for dx in (0, 1):
        ix = i1[:, 0] if dx else i0[:, 0]
        wx = w[:, 0] if dx else 1 - w[:, 0]
        for dy in (0, 1):
            iy = i1[:, 1] if dy else i0[:, 1]
            wy = w[:, 1] if dy else 1 - w[:, 1]
            for dz in (0, 1):
                iz = i1[:, 2] if dz else i0[:, 2]
                wz = w[:, 2] if dz else 1 - w[:, 2]
                out += wx * wy * wz * table[ix, iy, iz]
    return out


def _fade(frequency: float, pixel: float) -> float:
    """Amplitude kept for a pattern of ``frequency`` (cycles/unit) on pixels of size
    ``pixel`` (units): patterns finer than ~3 pixels fade out instead of aliasing."""
    period_px = 1.0 / max(frequency * pixel, 1e-9)
    return float(np.clip((period_px - 2.0) / 3.0, 0.0, 1.0))


def albedo_factor(app: PartAppearance, points: np.ndarray, pixel: float) -> np.ndarray:
    """RGB factors (P, 3) that turn the base colour into the textured albedo at object
    points (P, 3) of this part; ``pixel`` is the image's pixel size in object units."""
    t = app.coords(points)
    s, k = app.scale, app.kind
    ones = np.ones((len(t), 3))
    if k == "wood":
        # Growth rings of a log along axis 0, distorted by noise; fine streaks along it.
        turb = _value_noise(app.noise, t * [2.0, 6.0, 6.0] + 3.0)
        r = np.hypot(t[:, 1] + 0.37, t[:, 2] + 0.61) * s + 2.5 * turb
        ring = (0.5 + 0.5 * np.cos(2 * np.pi * r)) ** 2 * _fade(s, pixel)
        streak = (_value_noise(app.noise, t * [4.0, 90.0, 90.0]) - 0.5) * _fade(90.0, pixel)
        f = 1.0 - 0.6 * ring[:, None] * (1.0 - app.tint) + 0.2 * streak[:, None]
        return f * ones
    if k in ("fabric", "leather"):
        big = _value_noise(app.noise, t * s) - 0.5
        fine = (_value_noise(app.noise, t * 8 * s + 5.0) - 0.5) * _fade(8 * s, pixel)
        amp = 0.18 if k == "fabric" else 0.12
        return (1.0 + amp * big + 0.25 * fine)[:, None] * ones
    if k == "metal":
        brushed = (_value_noise(app.noise, t * [3.0, 120.0, 120.0]) - 0.5) * _fade(120.0, pixel)
        sheen = _value_noise(app.noise, t * s + 1.0) - 0.5
        return (1.0 + 0.12 * brushed + 0.35 * sheen)[:, None] * ones
    if k == "paint":
        return (1.0 + 0.05 * (_value_noise(app.noise, t * s) - 0.5))[:, None] * ones
    if k == "marble":
        warp = _value_noise(app.noise, t * s) + 0.5 * _value_noise(app.noise, t * 2 * s + 7.0)
        vein = np.abs(np.sin(np.pi * (t[:, 0] * s + 4.0 * warp))) ** 0.25
        return 1.0 - (1.0 - vein)[:, None] * (1.0 - app.tint)
    if k == "plaid":
        a = (np.floor(t[:, 0] * s) % 2 + np.floor(t[:, 1] * s) % 2) / 2 * _fade(s, pixel)
        mix = a[:, None] * (app.tint / np.maximum(app.color, 0.05) - 1.0)
        return np.clip(1.0 + 0.7 * mix, 0.2, 3.0)
    raise ValueError(f"unknown texture kind {k!r}; expected one of {KINDS + SHIFTED_KINDS}")
