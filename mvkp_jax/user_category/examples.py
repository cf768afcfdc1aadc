"""Meshes to try ``experiments.from_mesh`` on, made here (no third-party models).

``example_meshes()`` gives the procedural families' templates (chair, sofa, table, bed, in
the project's frame: +y up, front +x) and three shapes no family covers, each in a common
file convention of its own: a lathe-made vase (``trimesh.creation.revolve``, z up), a
monitor of boxes and a cylinder (glTF's y up, front +z) and an L-shaped desk
(``trimesh.creation.extrude_triangulation``, z up, front +y: the user sits in the L's
bay). ``EXAMPLE_FRAMES`` gives each
one's true up and front, so a frame guess can be checked against it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from mvkp_jax import atomic

# name -> (up, front) in the mesh's own frame.
EXAMPLE_FRAMES = {
    "chair": ("+y", "+x"), "sofa": ("+y", "+x"), "table": ("+y", "+x"), "bed": ("+y", "+x"),
    "vase": ("+z", "+x"), "monitor": ("+y", "+z"), "desk": ("+z", "+y"),
}


def vase() -> trimesh.Trimesh:
    """A lathe-made vase about +z (a foot, a belly, a neck and a lip), metres."""
    z = np.array([0.0, 0.0, 0.02, 0.12, 0.24, 0.32, 0.36, 0.38])
    r = np.array([0.0, 0.06, 0.07, 0.12, 0.09, 0.04, 0.045, 0.06])
    return trimesh.creation.revolve(np.stack([r, z], -1), sections=48)


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation((lo + hi) / 2)
    return mesh


def monitor() -> trimesh.Trimesh:
    """A flat screen on a neck and a foot, glTF frame (y up, front +z), metres."""
    screen = _box([-0.3, 0.15, -0.02], [0.3, 0.5, 0.02])
    neck = trimesh.creation.cylinder(radius=0.025, segment=[[0, 0.01, -0.06], [0, 0.2, -0.04]],
                                     sections=24)
    foot = _box([-0.12, 0.0, -0.09], [0.12, 0.015, 0.15])  # reaching forward under the screen
    return trimesh.util.concatenate([screen, neck, foot])


def desk() -> trimesh.Trimesh:
    """An L-shaped desk top on five legs, z up, front +y (the user sits in the bay of the
    L, facing its long bar), metres."""
    corners = np.array([[-0.8, -0.3], [0.8, -0.3], [0.8, 0.3], [-0.2, 0.3], [-0.2, 0.9],
                        [-0.8, 0.9]])
    triangles = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 5], [3, 4, 5]])
    top = trimesh.creation.extrude_triangulation(corners, triangles, 0.03)
    top.apply_translation([0, 0, 0.72])
    legs = [_box([x - 0.025, y - 0.025, 0.0], [x + 0.025, y + 0.025, 0.72])
            for x, y in ((-0.75, -0.25), (0.75, -0.25), (0.75, 0.25), (-0.75, 0.85),
                         (-0.25, 0.85))]
    return trimesh.util.concatenate([top, *legs])


def example_meshes() -> dict[str, trimesh.Trimesh]:
    """Every example by name (``EXAMPLE_FRAMES``' names)."""
    from mvkp_jax.shapes import template_instance

    out = {c: template_instance(c).mesh.copy() for c in ("chair", "sofa", "table", "bed")}
    out.update(vase=vase(), monitor=monitor(), desk=desk())
    return out


def export_examples(out_dir: str | Path) -> list[Path]:
    """Write each example to ``out_dir/<name>.obj`` (atomically); refuses to overwrite."""
    root = Path(out_dir)
    meshes = example_meshes()
    paths = [root / f"{name}.obj" for name in meshes]
    existing = [p.name for p in paths if p.exists()]
    if existing:
        raise FileExistsError(f"{root} already holds {', '.join(existing)}: nothing written")
    for path, mesh in zip(paths, meshes.values()):
        text = trimesh.exchange.obj.export_obj(mesh, include_color=False, include_texture=False)
        atomic.write_text(path, text)
    return paths
