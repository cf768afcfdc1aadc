"""Offscreen rendering throughput: colour + depth renders/s and ``render_view`` views/s.

    python -m benchmarks.render [--quick] [--size 224]

Cases (all at ``--size`` square, one reused EGL context, random views of
``render.sample_random_views``): an icosphere and a chair-like box mesh of ~20k faces each,
exact single-sample depth (the default) against pyrender's 4x MSAA, the mesh converted on
every call (no cache) against the cached conversion, and ``render_view`` (render + alpha-box
crop + sparse/dense keypoint projection and depth visibility). Writes
``benchmarks/results/render.json``. Target: >= 200 colour + depth renders/s.
"""

from __future__ import annotations

import os

import numpy as np
import pyrender
import trimesh
from absl import app, flags

from benchmarks.harness import format_table, median_us, write_results
from mvkp_jax import keypoints, render

FLAGS = flags.DEFINE_bool("quick", False, "fewer repeats (< 30 s)")
SIZE = flags.DEFINE_integer("size", 224, "square image size in pixels")


def chair_mesh(subdivisions: int = 4) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A seat, four legs and a backrest, subdivided to ~20k faces; and its 10 keypoints."""
    def box(lo, hi):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        b = trimesh.creation.box(hi - lo, trimesh.transformations.translation_matrix(
            (lo + hi) / 2))
        for _ in range(subdivisions):
            b = b.subdivide()
        return b

    parts = [box((-0.2, 0.0, -0.2), (0.2, 0.05, 0.2)), box((-0.2, 0.05, -0.2), (-0.16, 0.45, 0.2))]
    parts += [box((x, -0.4, z), (x + 0.04, 0.0, z + 0.04)) for x in (0.16, -0.2)
              for z in (0.16, -0.2)]
    f, b = 0.2, -0.16
    points = np.array([[f, -0.4, 0.2], [f, -0.4, -0.2], [-0.2, -0.4, -0.2], [-0.2, -0.4, 0.2],
                       [f, 0.05, 0.2], [f, 0.05, -0.2], [b, 0.05, -0.2], [b, 0.05, 0.2],
                       [b, 0.45, 0.2], [b, 0.45, -0.2]])
    return trimesh.util.concatenate(parts), points


def main(argv: list[str]) -> None:
    del argv
    timing = dict(warmup=5, repeat=50) if FLAGS.value else dict(warmup=10, repeat=300)
    size = SIZE.value
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    chair, chair_points = chair_mesh()
    views = render.sample_random_views(np.random.default_rng(0), 64)
    rows = []

    def add(case: str, faces: int, fn) -> None:
        counter = iter(range(10**9))
        us = median_us(lambda: fn(views[next(counter) % len(views)]), **timing)
        rows.append({"case": case, "faces": faces, "us": us, "per_s": 1e6 / us})

    cube = trimesh.creation.box((0.5, 0.5, 0.5))
    load_before = os.getloadavg()[0]
    with render.Renderer(size, size) as r:
        add("colour+depth cube (fixed cost)", len(cube.faces), lambda v: r.render(cube, *v))
        add("colour+depth icosphere", len(sphere.faces), lambda v: r.render(sphere, *v))
        add("colour+depth chair", len(chair.faces), lambda v: r.render(chair, *v))
        add("colour+depth chair, mesh converted every call", len(chair.faces),
            lambda v: r.render(pyrender.Mesh.from_trimesh(chair), *v))
        schema = keypoints.get_schema("chair")
        add("render_view chair (crop + 140 keypoints)", len(chair.faces),
            lambda v: render.render_view(r, chair, chair_points, schema, v, size))
    with render.Renderer(size, size, msaa=True) as r:
        add("colour+depth chair, pyrender 4x MSAA", len(chair.faces), lambda v: r.render(chair, *v))
    print(format_table(rows))
    # The machine is shared: the load average says how much of it the renders had.
    load = {"load_average_before": load_before, "load_average_after": os.getloadavg()[0]}
    print(load)
    path = write_results("render", rows, extra={"size": size, "quick": FLAGS.value, **load})
    print(f"wrote {path}")


if __name__ == "__main__":
    app.run(main)
