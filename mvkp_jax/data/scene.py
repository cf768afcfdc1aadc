"""Appearance of a rendered instance: textured materials, a contact shadow, camera artefacts.

``instance_look`` fixes one instance's materials (``shapes.textures``: a kind, colour,
gloss and texture frame per part) for all of its views; ``render_textured`` renders it
with those materials (per-part specular gloss) plus a flat part-id pass, back-projects
the depth buffer to object points and multiplies each pixel by its part's solid texture.
``contact_shadow`` darkens the ground under and beside the object (an ambient-occlusion
blob where it touches the floor and a soft shadow cast away from the key light);
``camera_artefacts`` adds blur, sensor noise and JPEG compression.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pyrender
import trimesh

from mvkp_jax import geometry, preprocess, render
from mvkp_jax.shapes import textures
from mvkp_jax.shapes.instance import ShapeInstance

SHADOW_SAMPLES = 3000


@dataclasses.dataclass
class InstanceLook:
    """One instance's materials and what rendering them needs.

    Attributes:
      parts: one ``textures.PartAppearance`` per part of the instance.
      mesh: the parts in their material colours and gloss (pyrender).
      ids: the part-id mesh (``render.part_id_mesh``).
      surface: (S, 3) object surface samples (contact shadow).
      floor: the object's lowest y (it stands on the plane y = floor).
      shifted: the held-out appearance (texture kinds, and lights in ``synthetic``).
    """

    parts: list[textures.PartAppearance]
    mesh: pyrender.Mesh
    ids: pyrender.Mesh
    surface: np.ndarray
    floor: float
    shifted: bool = False


def instance_look(instance: ShapeInstance, rng: np.random.Generator, *,
                  shifted: bool = False, smooth: bool = True) -> InstanceLook:
    """Sample the materials of ``instance`` (``shifted``: the held-out texture kinds)."""
    parts = list(instance.parts)
    apps = textures.sample_appearance(rng, parts, shifted=shifted)
    mesh = render.material_mesh(parts, [a.color for a in apps], [a.metallic for a in apps],
                                [a.roughness for a in apps], smooth=smooth)
    surface, _ = trimesh.sample.sample_surface(instance.mesh, SHADOW_SAMPLES,
                                               seed=int(rng.integers(2**31)))
    return InstanceLook(apps, mesh, render.part_id_mesh(parts), np.asarray(surface),
                        float(instance.mesh.bounds[0, 1]), shifted)


def render_textured(renderer: render.Renderer, look: InstanceLook, angles: np.ndarray,
                    distance: float, **render_kwargs) -> render.RenderOutput:
    """Render ``look`` and apply each part's texture at its visible surface points."""
    out = renderer.render(look.mesh, *angles, distance, **render_kwargs)
    ids = render.decode_part_ids(renderer.render(look.ids, *angles, distance, flat=True).color)
    rows, cols = np.nonzero(out.mask)
    if not len(rows):
        return out
    points = render.backproject(out.depth[rows, cols], rows, cols, angles, distance,
                                renderer.intrinsics)
    pixel = distance / renderer.intrinsics.focal  # object units per pixel near the centre
    part = ids[rows, cols]
    factor = np.ones((len(rows), 3))
    for k in np.unique(part):
        if 0 <= k < len(look.parts):
            sel = part == k
            factor[sel] = textures.albedo_factor(look.parts[k], points[sel], pixel)
    color = out.color.astype(np.float32)
    color[rows, cols] *= factor.astype(np.float32)
    out.color = np.clip(color, 0, 255).astype(np.uint8)
    return out


def contact_shadow(rng: np.random.Generator, look: InstanceLook, angles: np.ndarray,
                   distance: float, intrinsics: geometry.Intrinsics,
                   transform: preprocess.CropTransform, size: int,
                   light_dir: np.ndarray | None) -> np.ndarray:
    """Shadow darkness (S, S) in [0, 1) on the ground plane, in crop pixels.

    Surface points near the floor splat an occlusion blob straight below them; with a
    ``light_dir`` (3,) (towards the light), every point also casts onto the floor away
    from the light, fading with its height.
    """
    p = look.surface
    h = np.maximum(p[:, 1] - look.floor, 0.0)
    drops = [(p * [1, 0, 1] + [0, look.floor, 0], np.exp(-h / 0.04))]
    if light_dir is not None:
        d = np.asarray(light_dir, float) / np.linalg.norm(light_dir)
        d[1] = max(d[1], 0.35)
        cast = p - (h / d[1])[:, None] * d
        cast[:, 1] = look.floor
        drops.append((cast, 0.6 * np.exp(-h / 0.5)))
    acc = np.zeros((size, size), np.float32)
    for pts, w in drops:
        pix, depth = geometry.project_points(pts, *angles, distance, intrinsics)
        uv = transform.apply(pix)
        col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        ok = (depth > 0) & (col >= 0) & (col < size) & (row >= 0) & (row < size)
        np.add.at(acc, (row[ok], col[ok]), w[ok].astype(np.float32))
    if not acc.any():
        return acc
    sigma = max(1.0, 0.02 * size * rng.uniform(0.6, 1.6))
    acc = cv2.GaussianBlur(acc, (0, 0), sigma)
    lit = acc[acc > 1e-6]
    if not lit.size:  # every drop landed outside the crop, or blurred to nothing
        return np.zeros_like(acc)
    ref = np.percentile(lit, 90)
    return (rng.uniform(0.25, 0.6) * np.clip(acc / max(ref, 1e-6), 0, 1)).astype(np.float32)


def camera_artefacts(rng: np.random.Generator, image: np.ndarray, blur_prob: float = 0.3,
                     jpeg_prob: float = 0.5) -> np.ndarray:
    """Defocus blur, sensor noise and JPEG compression of an (S, S, 3) float image in
    [0, 255]; returns uint8."""
    if rng.random() < blur_prob:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.3, 1.0))
    image = image + rng.normal(0.0, rng.uniform(0.0, 6.0), image.shape).astype(np.float32)
    image = np.clip(image, 0, 255).astype(np.uint8)
    if rng.random() < jpeg_prob:
        quality = int(rng.integers(25, 92))
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            image = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).reshape(image.shape)
    return image
