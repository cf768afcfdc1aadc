"""The normalised mesh drawn from a few views with its keypoints (``frame.png``): a check
that the up and front axes came out right."""

from __future__ import annotations

import types

import cv2
import numpy as np
import trimesh

from mvkp_jax import geometry

# name, (azimuth, elevation, tilt): azimuth 0 sees the front, 270 the left side (+z).
VIEWS = (("front (az 0)", (0.0, 10.0, 0.0)), ("left side (az 270)", (270.0, 10.0, 0.0)),
         ("3/4 (az 45, el 30)", (45.0, 30.0, 0.0)), ("top (el 89)", (0.0, 89.0, 0.0)))
COLOR = (0.6, 0.55, 0.5, 1.0)


def preview_image(mesh: trimesh.Trimesh, keypoints: np.ndarray, tile: int = 256
                  ) -> np.ndarray:
    """A (tile, 4 * tile, 3) uint8 RGB strip of ``VIEWS`` of ``mesh`` (project frame,
    diagonal 1) with ``keypoints`` (N, 3) drawn and numbered."""
    import pyrender  # only when drawing

    from mvkp_jax.shapes import preview as shapes_preview

    shown = mesh.copy()
    shown.visual = trimesh.visual.ColorVisuals(
        shown, vertex_colors=np.tile((np.array(COLOR) * 255).astype(np.uint8),
                                     (len(shown.vertices), 1)))
    inst = types.SimpleNamespace(mesh=shown, keypoints=np.asarray(keypoints, float))
    renderer = pyrender.OffscreenRenderer(tile, tile)
    try:
        tiles = [shapes_preview.render_instance(renderer, inst, angles, distance=2.2)
                 for _, angles in VIEWS]
    finally:
        renderer.delete()
    for (title, angles), img in zip(VIEWS, tiles):
        intr = geometry.Intrinsics.centered(1.2 * tile, tile, tile)
        uv, _ = geometry.project_points(inst.keypoints, *angles, 2.2, intr)
        for i, (u, v) in enumerate(uv):
            cv2.putText(img, str(i), (int(u) + 3, int(v) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
        cv2.rectangle(img, (0, 0), (tile - 1, tile - 1), (200, 200, 200), 1)
    return np.concatenate(tiles, axis=1)


def preview_png(mesh: trimesh.Trimesh, keypoints: np.ndarray, tile: int = 256) -> bytes:
    """``preview_image`` encoded as PNG bytes."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(preview_image(mesh, keypoints, tile),
                                                cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
