"""Contact sheets of random family instances (for looking at the families)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mvkp_jax import render  # noqa: F401  (first: pyrender's NumPy 2 shim; EGL is the package's)
import pyrender

from mvkp_jax import geometry
from mvkp_jax.shapes import get_family
from mvkp_jax.shapes.instance import ShapeInstance


def render_instance(renderer: pyrender.OffscreenRenderer, inst: ShapeInstance,
                    angles: tuple[float, float, float], distance: float = 1.7,
                    focal: float | None = None, keypoints: bool = True) -> np.ndarray:
    """Colour render (H, W, 3) uint8 on white, sparse keypoints drawn as dots."""
    w, h = renderer.viewport_width, renderer.viewport_height
    focal = focal or 1.2 * w
    scene = pyrender.Scene(bg_color=[1.0, 1.0, 1.0, 1.0], ambient_light=[0.35] * 3)
    scene.add(pyrender.Mesh.from_trimesh(inst.mesh, smooth=True))
    pose = geometry.camera_pose(*angles, distance)
    scene.add(pyrender.IntrinsicsCamera(focal, focal, w / 2, h / 2, znear=0.05, zfar=10),
              pose=pose)
    scene.add(pyrender.DirectionalLight(intensity=3.0), pose=pose)
    color, _ = renderer.render(scene)
    color = np.ascontiguousarray(color[..., :3])
    if keypoints:
        intr = geometry.Intrinsics.centered(focal, w, h)
        uv, _ = geometry.project_points(inst.keypoints, *angles, distance, intr)
        for i, (u, v) in enumerate(uv):
            hue = int(180 * i / len(uv))
            bgr = cv2.cvtColor(np.uint8([[[hue, 255, 255]]]), cv2.COLOR_HSV2RGB)[0, 0]
            cv2.circle(color, (int(u), int(v)), 3, tuple(int(c) for c in bgr), -1)
    return color


def contact_sheet(category: str, n: int, path: str | Path, seed: int = 0,
                  tile: int = 160, keypoints: bool = True) -> Path:
    """Write a PNG grid of ``n`` random instances of ``category`` at random 3/4 views."""
    family = get_family(category)
    rng = np.random.default_rng(seed)
    renderer = pyrender.OffscreenRenderer(tile, tile)
    try:
        tiles = []
        for _ in range(n):
            inst = family.sample(rng)
            angles = (rng.uniform(20, 70) + 180 * (rng.random() < 0.2), rng.uniform(10, 30), 0.0)
            tiles.append(render_instance(renderer, inst, angles, keypoints=keypoints))
    finally:
        renderer.delete()
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    sheet = np.full((rows * tile, cols * tile, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[r * tile:(r + 1) * tile, c * tile:(c + 1) * tile] = t
    path = Path(path)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return path
