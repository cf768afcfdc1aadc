"""Inference latency of ``PoseEstimator``: cached template descriptors vs recomputing them.

    python -m benchmarks.inference [--quick] [--shapes=1x3x96,8x3x96]

The estimator is built without training (random init, CPU preset widths) from
``CorrespondencePoseModel(pose_model_config(config))`` and template views rendered by
``render_template_views("chair", m, size)``. For each case it times the logits path
(encoder on the query, correspondence maps, pose network):

* ``cached``: ``PoseEstimator.logits_fn`` (template descriptors computed once, at build);
* ``uncached``: template descriptors recomputed every call, as ONE jitted function
  (encoder on query + m templates, maps, pose network): the fair recompute baseline;
* ``uncached_project``: ``PoseEstimator.logits_uncached`` as it is.

Cases (``--shapes``, batch x m x input size): batch 1 and 8 at m = 3, 96 px (``--quick``:
these only); m = 1..7 (batch 1, 96 px); input 96..224 px (batch 1, m = 3). Rows {case, group,
cached_us, uncached_us, speedup, per_image_ms, images_per_s, ...}; the targets are those of
B=1 m=3 96px (None when it is not among the cases). Writes ``--output`` (default
``runs/benchmarks/inference.json``) and, without ``--quick``, the plot beside it (``.png``);
``--record``: also the tracked ``benchmarks/results/inference.json`` and ``.png``.
"""

from __future__ import annotations

import os
import statistics
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import app, flags
from flax import nnx

from benchmarks import bench_flags
from benchmarks.bench_flags import check_outputs
from benchmarks.harness import (
    format_table,
    median_us,
    median_wall_cpu_us,
    output_paths,
    write_results,
)
from mvkp_jax.configs import default as default_config
from mvkp_jax import cli, runtime
from mvkp_jax.data.clean_renders import render_template_views
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.model_config import pose_model_config
from mvkp_jax.models import layers
from mvkp_jax.models.pose_model import CorrespondencePoseModel

# The authors' released PyTorch pose network alone, per image, on this machine (the issue).
AUTHORS_POSE_NET_MS = 2260.0
REFERENCE_CASE = (1, 3, 96)   # batch, m, size of the targets


def make_config(num_views: int, image_size: int) -> ml_collections.ConfigDict:
    """The default (CPU preset) config with ``num_views`` templates at ``image_size`` px."""
    if num_views < 1 or image_size < 16:
        raise ValueError(f"need num_views >= 1 and image_size >= 16; got {num_views}, "
                         f"{image_size}")
    config = default_config.get_config()
    config.model.num_views = num_views
    config.data.image_size = image_size
    return config


def build_estimator(config: ml_collections.ConfigDict
                    ) -> tuple[PoseEstimator, dict[str, np.ndarray]]:
    """An untrained estimator and the template views it caches."""
    m, size = int(config.model.num_views), int(config.data.image_size)
    templates = render_template_views(config.category, m, size,
                                      elevation=float(config.model.template_elevation))
    model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(0))
    # One forward pass per image, as the recompute path: the test-time flip would double both.
    return PoseEstimator(config, model, templates, test_time_flip=False), templates


def make_recompute_fn(estimator: PoseEstimator):
    """One jitted ``(images, template_images, template_keypoints) -> logits`` that recomputes
    the template descriptors inside the same XLA program."""
    graphdef, state = nnx.split(estimator.model)

    @jax.jit
    def logits(state, images, template_images, template_keypoints):
        model = nnx.merge(graphdef, state)
        return model(images, model.template_descriptors(template_images, template_keypoints))

    return lambda *args: logits(state, *args)


def _compiled_unfused(fn, *args):
    """``fn`` (a fresh ``jax.jit``) compiled with the reference layers
    (``layers.reference_layers()`` while it traces), for timing beside the fast path."""
    with layers.reference_layers():
        jax.block_until_ready(fn(*args))
    return fn


def time_case(estimator: PoseEstimator, templates: dict[str, np.ndarray], batch: int,
              *, project_uncached: bool = True, rounds: int = 3, **timing: Any
              ) -> dict[str, float]:
    """Median microseconds per call of each variant on a random (batch, S, S, 3) input.

    The variants are timed in turn, ``rounds`` times over (interleaved, so that a change of
    the machine's load hits all of them); each keeps the median over rounds of its medians.
    ``*_reference_us``: the same programs traced under ``layers.reference_layers()`` (the
    pose network's 1x1 convolutions one per branch: the path before the fused one).
    """
    size = estimator.image_size
    images = jnp.asarray(np.random.default_rng(0).random((batch, size, size, 3), np.float32))
    t_images = jnp.asarray(templates["image"], jnp.float32)
    t_keypoints = jnp.asarray(templates["keypoints"], jnp.float32)
    recompute = make_recompute_fn(estimator)
    cached = estimator.logits_fn(images)
    fused = recompute(images, t_images, t_keypoints)
    # Same network, same inputs: recomputing the descriptors must give the cached logits.
    for head in cached:
        np.testing.assert_allclose(np.asarray(fused[head]), np.asarray(cached[head]),
                                   rtol=1e-4, atol=1e-4, err_msg=f"{head} logits")
    graphdef, state = nnx.split(estimator.model.encoder)
    encode = jax.jit(lambda s, x: nnx.merge(graphdef, s)(x))
    cached_ref = _compiled_unfused(jax.jit(estimator._logits), estimator._state, images,
                                   estimator.template_desc)
    recompute_ref = make_recompute_fn(estimator)
    _compiled_unfused(recompute_ref, images, t_images, t_keypoints)
    for head, ref in cached_ref(estimator._state, images, estimator.template_desc).items():
        np.testing.assert_allclose(np.asarray(ref), np.asarray(cached[head]), rtol=1e-4,
                                   atol=1e-4, err_msg=f"{head} logits, reference layers")
    variants = {
        "encoder_us": lambda: encode(state, images),
        "cached_us": lambda: estimator.logits_fn(images),
        "uncached_us": lambda: recompute(images, t_images, t_keypoints),
        "cached_reference_us": lambda: cached_ref(estimator._state, images,
                                                  estimator.template_desc),
        "uncached_reference_us": lambda: recompute_ref(images, t_images, t_keypoints),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    cpu: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(rounds):
        for key, fn in variants.items():
            wall_us, cpu_us = median_wall_cpu_us(lambda fn=fn: jax.block_until_ready(fn()),
                                                 **timing)
            times[key].append(wall_us)
            cpu[key].append(cpu_us)
    out = {k: statistics.median(v) for k, v in times.items()}
    out.update({k.replace("_us", "_cpu_us"): statistics.median(v) for k, v in cpu.items()})
    if project_uncached:
        # Fewer repeats: this path re-traces its template function on every call.
        out["uncached_project_us"] = median_us(lambda: jax.block_until_ready(
            estimator.logits_uncached(images, t_images, t_keypoints)), warmup=1,
            repeat=max(3, timing.get("repeat", 3) // 4))
    return out


def make_row(case: str, group: str, batch: int, num_views: int, image_size: int,
             t: dict[str, float]) -> dict[str, Any]:
    """Result row; ``per_image_ms`` and ``images_per_s`` are those of the cached path,
    ``encoder_us`` the query encoder alone (the rest is maps + pose network)."""
    row = {"case": case, "group": group, "batch": batch, "m": num_views,
           "image_size": image_size, "cached_us": t["cached_us"],
           "uncached_us": t["uncached_us"], "speedup": t["uncached_us"] / t["cached_us"],
           "per_image_ms": t["cached_us"] / batch / 1e3,
           "images_per_s": batch / (t["cached_us"] * 1e-6),
           "uncached_per_image_ms": t["uncached_us"] / batch / 1e3,
           "encoder_us": t["encoder_us"], "maps_and_pose_us": t["cached_us"] - t["encoder_us"]}
    if "cached_reference_us" in t:   # the reference layers, timed beside (``time_case``)
        row.update({"cached_reference_us": t["cached_reference_us"],
                    "uncached_reference_us": t["uncached_reference_us"],
                    "speedup_reference": t["uncached_reference_us"] / t["cached_reference_us"],
                    "cached_over_reference": t["cached_us"] / t["cached_reference_us"]})
    row.update({k: v for k, v in t.items() if k.endswith("_cpu_us")})
    if "cached_cpu_us" in t:
        row["speedup_cpu"] = t["uncached_cpu_us"] / t["cached_cpu_us"]
        row["cached_over_reference_cpu"] = t["cached_cpu_us"] / t["cached_reference_cpu_us"]
    if "uncached_project_us" in t:
        row["uncached_project_us"] = t["uncached_project_us"]
    return row


def case_group(batch: int, num_views: int, image_size: int) -> str:
    """The row's group: what the case varies from B=1 m=3 96px ("other": more than one)."""
    if (num_views, image_size) == (3, 96):
        return "batch"
    if batch == 1 and image_size == 96:
        return "views"
    if batch == 1 and num_views == 3:
        return "size"
    return "other"


def case_list(quick: bool, shapes: Sequence[tuple[int, int, int]] | None = None
              ) -> list[tuple[str, int, int, int]]:
    """(group, batch, m, image size) of every case: of ``shapes`` (batch, m, size) when
    given, else the default ones, without duplicates."""
    if shapes is None:
        shapes = [(1, 3, 96), (8, 3, 96)]
        if not quick:
            shapes += [(1, m, 96) for m in range(1, 8) if m != 3]
            shapes += [(1, 3, s) for s in (128, 160, 192, 224)]
    return [(case_group(*shape), *shape) for shape in shapes]


def plot(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Per-image latency (batch 1) vs m and vs input size, cached and recomputed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b1 = [r for r in rows if r["batch"] == 1]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key, fixed, label in ((axes[0], "m", ("image_size", 96), "template views m"),
                                  (axes[1], "image_size", ("m", 3), "input size (px)")):
        sel = sorted((r for r in b1 if r[fixed[0]] == fixed[1]), key=lambda r: r[key])
        xs = [r[key] for r in sel]
        ax.plot(xs, [r["cached_us"] / 1e3 for r in sel], "o-", label="cached descriptors")
        ax.plot(xs, [r["uncached_us"] / 1e3 for r in sel], "s--", label="recomputed per call")
        ax.set(xlabel=label, ylabel="latency per image (ms, batch 1)",
               title=f"{fixed[0]} = {fixed[1]}")
        ax.set_xticks(xs)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("PoseEstimator logits path, CPU preset (untrained)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """This benchmark's flags (``bench_flags``: defined only when it runs as a command)."""
    fv = flag_values
    flags.DEFINE_bool("quick", False, "Batch 1 and 8 at m = 3, 96 px only (< 90 s).",
                      flag_values=fv)
    flags.DEFINE_bool("no_project_uncached", False, "Skip PoseEstimator.logits_uncached (it "
                      "re-traces every call).", flag_values=fv)
    flags.DEFINE_integer("rounds", None, "Interleaved timing rounds per case (default 3 with "
                         "--quick, else 5).", flag_values=fv)
    bench_flags.define_shapes("shapes", None, "The cases: batch x template views m x input size "
                          "(default: those of the module docstring).",
                          ("batch", "m", "size"), fv, example="1x3x96")
    bench_flags.define_output_flags("inference", fv)
    bench_flags.define_old_spellings(fv, "no_project_uncached")
    flags.adopt_module_key_flags(bench_flags, flag_values=fv)
    flags.adopt_module_key_flags(cli, flag_values=fv)  # --verbose in --help


def options(fv: flags.FlagValues) -> types.SimpleNamespace:
    """What ``main`` runs, from the parsed flags; refuses (``app.UsageError``) an output it
    would not write and a case too small to build."""
    check_outputs("inference", fv.output, fv.record, suffixes=(".json", ".png"))
    cases = case_list(fv.quick, fv.shapes)
    for _, _, m, size in cases:
        try:
            make_config(m, size)
        except ValueError as err:
            raise app.UsageError(f"--shapes: {err}") from err
    return types.SimpleNamespace(
        quick=fv.quick, project_uncached=not fv.no_project_uncached, cases=cases,
        timing={"warmup": 2, "repeat": 10} if fv.quick else {"warmup": 3, "repeat": 30},
        rounds=fv.rounds or (3 if fv.quick else 5), output=fv.output, record=fv.record)


def print_targets(ref: dict[str, Any]) -> None:
    """The B=1 m=3 96px row against the issue's targets."""
    print(f"m=3 batch 1: cached {ref['per_image_ms']:.1f} ms/image (target <= 10), "
          f"{ref['speedup']:.2f}x faster than recomputing (target >= 3); the authors' PyTorch "
          f"pose network alone: {AUTHORS_POSE_NET_MS:.0f} ms")
    print(f"  before (reference layers): cached {ref['cached_reference_us'] / 1e3:.1f}"
          f" ms, {ref['speedup_reference']:.2f}x; fused/reference cached time "
          f"{ref['cached_over_reference']:.2f} (process CPU time: "
          f"{ref['cached_over_reference_cpu']:.2f}; cached speedup in CPU time "
          f"{ref['speedup_cpu']:.2f}x)")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    args = options(flags.FLAGS)
    runtime.enable_compilation_cache()
    load_start = os.getloadavg()
    rows = []
    estimators: dict[tuple[int, int], tuple[PoseEstimator, dict]] = {}
    for group, batch, m, size in args.cases:
        if (m, size) not in estimators:
            estimators = {(m, size): build_estimator(make_config(m, size))}   # keep one alive
        estimator, templates = estimators[m, size]
        t = time_case(estimator, templates, batch, project_uncached=args.project_uncached,
                      rounds=args.rounds, **args.timing)
        rows.append(make_row(f"B={batch} m={m} {size}px", group, batch, m, size, t))
        print(format_table(rows[-1:]), flush=True)
    print(format_table(rows))
    ref = next((r for r in rows if (r["batch"], r["m"], r["image_size"]) == REFERENCE_CASE),
               None)
    targets = {"speedup_m3_b1": None if ref is None else ref["speedup"], "speedup_target": 3.0,
               "latency_b1_ms": None if ref is None else ref["per_image_ms"],
               "latency_target_ms": 10.0, "authors_pose_net_ms": AUTHORS_POSE_NET_MS}
    if ref is not None:
        print_targets(ref)
    paths = write_results("inference", rows, extra={
        "timing": args.timing, "rounds": args.rounds, "targets": targets,
        "threads": len(os.sched_getaffinity(0)), "load_average_start": load_start,
        "load_average": os.getloadavg()}, output=args.output, record=args.record)
    if not args.quick:
        paths += [plot(rows, png) for png in
                  output_paths("inference", args.output, args.record, suffix=".png")]
    for path in paths:
        print(f"wrote {path}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
