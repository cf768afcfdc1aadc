"""A family from one mesh: training instances made by deforming it, keypoints carried along.

An instance is the normalised mesh under an anisotropic scale (per-axis factors
``exp(N(0, scale))``) and then a smooth warp: the thin-plate spline (as ``dense_surface``
carries points between models) that moves every keypoint by a random offset
(``N(0, offset)`` per axis, at most ``MAX_OFFSET_FRACTION`` of its distance to the nearest
other keypoint, so that the warp does not fold), anchored by the corners of a box twice the
object's size, which stay put. The keypoints are vertices moved exactly by their offsets, so
they stay on the deformed surface. A left-right symmetric category gets mirrored offsets (and
none across the plane for points on it): its instances stay symmetric and the mirror flip
stays right. ``finalize`` then centres and scales the instance to diagonal 1, as the
procedural families do.

``mode`` sets the strengths (``STRENGTHS``): ``instance`` (the known object: small changes of
proportion, for a pose estimator of this one object) or ``category`` (larger ones, for
objects like it). The family's discrete style is the deformation's size: ``near`` (the
mode's strengths) for training, validation and the in-family test, ``far`` (``FAR_FACTOR``
times stronger) held out for the out-of-family test split ``test_ood``.

Parameters are ``{"deformation": "near" | "far", "seed": int}`` (plain JSON, as a synthetic
set's meta.json stores them); the template is ``seed`` None: the mesh itself.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import trimesh
from scipy import spatial
from scipy.interpolate import RBFInterpolator

from mvkp_jax.shapes import materials, styles
from mvkp_jax.shapes.instance import ShapeInstance, finalize
from mvkp_jax.user_category.definition import CategoryDefinition

STYLE = styles.StyleAxis("deformation", ("near", "far"), (0.75, 0.25), ("far",))
STRENGTHS = {"instance": {"scale": 0.04, "offset": 0.01},
             "category": {"scale": 0.15, "offset": 0.035}}
FAR_FACTOR = 2.0
MAX_OFFSET_FRACTION = 0.3
MAX_PARTS = 16  # more connected components than this: one part (a triangle soup)
MAX_FLAT_FACES = 200_000  # up to this, faces get their own vertices (sharp shading)
TEMPLATE_COLOR = (0.55, 0.5, 0.45, 1.0)
TEMPLATE_PARAMS: dict[str, Any] = {"deformation": "near", "seed": None}


def sample_params(definition: CategoryDefinition, rng: np.random.Generator,
                  held_out: bool | None = None) -> dict[str, Any]:
    """One instance's parameters (``held_out``: see ``styles.StyleAxis.pick``)."""
    return {"deformation": STYLE.pick(rng, held_out), "seed": int(rng.integers(2**31 - 1))}


def keypoint_offsets(points: np.ndarray, pairs, rng: np.random.Generator, sigma: float,
                     left_right: bool) -> np.ndarray:
    """Random offsets (N, 3) of keypoints (N, 3): mirrored on pairs when ``left_right``."""
    p = np.asarray(points, float)
    off = rng.normal(0.0, sigma, p.shape)
    nearest = spatial.cKDTree(p).query(p, k=2)[0][:, 1] if len(p) > 1 else np.ones(1)
    norm = np.linalg.norm(off, axis=1)
    off *= np.minimum(1.0, MAX_OFFSET_FRACTION * nearest / np.maximum(norm, 1e-12))[:, None]
    if left_right:
        paired = np.zeros(len(p), bool)
        for left, right in pairs:
            off[right] = off[left] * [1.0, 1.0, -1.0]
            paired[[left, right]] = True
        off[~paired, 2] = 0.0  # on the mirror plane
    return off


def deform(vertices: np.ndarray, points: np.ndarray, pairs, rng: np.random.Generator,
           scale: float, offset: float, left_right: bool) -> tuple[np.ndarray, np.ndarray]:
    """Deformed vertices (V, 3) and keypoints (N, 3) (module docstring)."""
    factors = np.exp(rng.normal(0.0, scale, 3))
    v = np.asarray(vertices, float) * factors
    p = np.asarray(points, float) * factors
    off = keypoint_offsets(p, pairs, rng, offset, left_right)
    half = np.abs(v).max(axis=0)
    corners = np.array([[sx, sy, sz] for sx in (-2, 2) for sy in (-2, 2) for sz in (-2, 2)],
                       float) * half
    centres = np.concatenate([p, corners])
    field = RBFInterpolator(centres, np.concatenate([off, np.zeros_like(corners)]),
                            kernel="thin_plate_spline", degree=1)
    return v + field(v), p + off


@functools.lru_cache(maxsize=8)
def _components(root: str, version: int) -> tuple[np.ndarray, ...]:
    """Face indices of the mesh's parts (connected components, or one part)."""
    from mvkp_jax.user_category.definition import read_definition

    mesh = read_definition(root).mesh()
    del version  # part of the cache key
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, len(mesh.faces))
    count = int(labels.max()) + 1 if len(labels) else 1
    if not 2 <= count <= MAX_PARTS:
        return (np.arange(len(mesh.faces)),)
    return tuple(np.flatnonzero(labels == k) for k in range(count))


def _coloured_part(vertices: np.ndarray, faces: np.ndarray, rgba) -> trimesh.Trimesh:
    flat = len(faces) <= MAX_FLAT_FACES
    if flat:
        part = trimesh.Trimesh(vertices[faces].reshape(-1, 3),
                               np.arange(3 * len(faces)).reshape(-1, 3), process=False)
    else:
        used, inverse = np.unique(faces, return_inverse=True)
        part = trimesh.Trimesh(vertices[used], inverse.reshape(-1, 3), process=False)
    colors = np.tile((np.clip(np.asarray(rgba, float), 0, 1) * 255).astype(np.uint8),
                     (len(part.vertices), 1))
    part.visual = trimesh.visual.ColorVisuals(part, vertex_colors=colors)
    return part


def build(definition: CategoryDefinition, params: dict[str, Any]) -> ShapeInstance:
    """The instance of ``params`` (``sample_params``; ``seed`` None: the mesh itself)."""
    mesh = definition.mesh()
    vertices = np.asarray(mesh.vertices, float)
    points = np.asarray(definition.keypoints, float)
    parts = _components(str(definition.root), definition.version)
    if params.get("seed") is None:
        colors = [TEMPLATE_COLOR] * len(parts)
    else:
        rng = np.random.default_rng([int(params["seed"]), 1])
        strength = STRENGTHS[definition.mode]
        factor = FAR_FACTOR if STYLE.of(params) == "far" else 1.0
        vertices, points = deform(vertices, points, definition.pairs, rng,
                                  factor * strength["scale"], factor * strength["offset"],
                                  bool(definition.symmetry.get("left_right", False)))
        main = materials.random_finish(rng, ("wood", "metal", "paint"), (0.4, 0.25, 0.35))[1]
        other = materials.random_finish(rng, ("wood", "metal", "paint"))[1]
        colors = [other if rng.random() < 0.25 else main for _ in parts]
    meshes = [_coloured_part(vertices, np.asarray(mesh.faces)[idx], c)
              for idx, c in zip(parts, colors)]
    return finalize(definition.name, meshes, points, params)
