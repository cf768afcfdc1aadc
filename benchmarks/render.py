"""Offscreen rendering throughput: colour + depth renders/s and ``render_view`` views/s.

    python -m benchmarks.render [--quick] [--size=224]

Cases (all at ``--size`` square, one reused EGL context, random views of
``render.sample_random_views``): an icosphere and a chair-like box mesh of ~20k faces each,
exact single-sample depth (the default) against pyrender's 4x MSAA, the mesh converted on
every call (no cache) against the cached conversion, and ``render_view`` (render + alpha-box
crop + sparse/dense keypoint projection and depth visibility), also on the project's
procedural chair and sofa templates (``shapes``: 10^2-10^3 faces, the meshes actually
rendered). Writes ``--output`` (default ``runs/benchmarks/render.json``; ``--record``: also
the tracked ``benchmarks/results/render.json``). Target: >= 200 colour + depth renders/s.
"""

from __future__ import annotations

import os

import numpy as np
import pyrender
import trimesh
from absl import app, flags

from benchmarks import bench_flags
from benchmarks.bench_flags import check_outputs
from benchmarks.harness import (
    format_table,
    median_us,
    write_results,
)
from mvkp_jax import cli, keypoints, render, shapes


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """This benchmark's flags (``bench_flags``: defined only when it runs as a command)."""
    fv = flag_values
    flags.DEFINE_bool("quick", False, "Fewer repeats (< 30 s).", flag_values=fv)
    flags.DEFINE_integer("rounds", None, "Interleaved rounds, best median kept (default 1 "
                         "with --quick, else 5).", flag_values=fv)
    flags.DEFINE_integer("size", 224, "Square image size in pixels.", lower_bound=1,
                         flag_values=fv)
    bench_flags.define_output_flags("render", fv)
    flags.adopt_module_key_flags(bench_flags, flag_values=fv)
    flags.adopt_module_key_flags(cli, flag_values=fv)  # --verbose in --help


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
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    args = flags.FLAGS
    check_outputs("render", args.output, args.record)
    timing = dict(warmup=3, repeat=30) if args.quick else dict(warmup=5, repeat=60)
    rounds = args.rounds or (1 if args.quick else 5)
    size = args.size
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    cube = trimesh.creation.box((0.5, 0.5, 0.5))
    chair, chair_points = chair_mesh()
    schema = keypoints.get_schema("chair")
    views = render.sample_random_views(np.random.default_rng(0), 64)
    exact, msaa = render.Renderer(size, size), render.Renderer(size, size, msaa=True)
    cases = [
        ("colour+depth cube (fixed cost)", cube, lambda r, v: r.render(cube, *v)),
        ("colour+depth icosphere", sphere, lambda r, v: r.render(sphere, *v)),
        ("colour+depth chair", chair, lambda r, v: r.render(chair, *v)),
        ("colour+depth chair, pyrender 4x MSAA", chair, lambda r, v: msaa.render(chair, *v)),
        ("colour+depth chair, mesh converted every call", chair,
         lambda r, v: r.render(pyrender.Mesh.from_trimesh(chair), *v)),
        ("render_view chair (crop + 140 keypoints)", chair,
         lambda r, v: render.render_view(r, chair, chair_points, schema, v, size)),
    ]
    for category in ("chair", "sofa"):  # the project's procedural templates
        t = shapes.template_instance(category)
        cases.append((f"colour+depth {category} template", t.mesh,
                      lambda r, v, t=t: r.render(t.mesh, *v)))
        cases.append((f"render_view {category} template", t.mesh,
                      lambda r, v, t=t, c=category: render.render_view(
                          r, t.mesh, t.keypoints, c, v, size)))
    # The machine is shared and noisy: interleave the cases over rounds, keep each best median.
    best = {name: float("inf") for name, _, _ in cases}
    loads = [os.getloadavg()[0]]
    for _ in range(rounds):
        for name, _, fn in cases:
            counter = iter(range(10**9))
            us = median_us(lambda: fn(exact, views[next(counter) % len(views)]), **timing)
            best[name] = min(best[name], us)
        loads.append(os.getloadavg()[0])
    exact.close()
    msaa.close()
    rows = [{"case": name, "faces": len(mesh.faces), "us": best[name], "per_s": 1e6 / best[name]}
            for name, mesh, _ in cases]
    print(format_table(rows))
    print(f"load average (2 cores shared with others) per round: {loads}")
    for path in write_results("render", rows, extra={"size": size, "rounds": rounds,
                                                     "load_average": loads},
                              output=args.output, record=args.record):
        print(f"wrote {path}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
