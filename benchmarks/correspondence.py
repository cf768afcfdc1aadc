"""Correspondence maps (mvK): jitted JAX vs NumPy vs PyTorch CPU eager, and the GEMM floor.

    python -m benchmarks.correspondence [--quick] [--shapes=8x56x64,16x28x64]

For every case (``--shapes``, batch x map side x d; by default B in {1, 8} x map {28, 56} x d
in {64, 128}; m = 3 views, N = 10 keypoints, template descriptors given) it times the public
``correspondence_maps`` under ``jax.jit`` (compile time separately: first call of a fresh jit),
the NumPy peer and the PyTorch peer (run in ``.venv-torch``, timing itself on the same inputs;
``--no_torch`` skips it), checks all three agree to 1e-5, and derives the arithmetic floor =
GEMM FLOPs / float32 GEMM rate measured in the same run. The machine is shared and noisy, so
the whole measurement is repeated ``--rounds`` times (each round: every JAX case, then the
torch peer on the same cases), and each implementation reports the median over rounds of its
per-round medians; ``jax_over_torch`` is the median of the per-round ratios, and the load
average is recorded at the start and the end. ``--sync_dispatch`` sets
``jax_cpu_enable_async_dispatch=False`` first (the CPU client then runs each call on the
calling thread; see RESULTS.md). It also records the bfloat16-input precision sweep
(``--precision_shapes``: time and map error against float64), the time split of one small
call (B=1 28x28 d=64) and the softmax-temperature sweep that chose ``DEFAULT_TEMPERATURE``.
Writes ``--output`` (default ``runs/benchmarks/correspondence.json``; ``--record``: also the
tracked ``benchmarks/results/correspondence.json``). The hyphenated spellings of the recorded
commands (``--sync-dispatch``) still work.
"""

from __future__ import annotations

import functools
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags

from benchmarks import bench_flags
from benchmarks.bench_flags import check_outputs
from benchmarks.harness import (
    format_table,
    median_us,
    median_wall_cpu_us,
    timed_once_us,
    write_results,
)
from benchmarks.peers.correspondence_numpy import correspondence_maps_numpy
from benchmarks.peers.subprocess_peer import run_torch_script, torch_python
from mvkp_jax import cli
from mvkp_jax import correspondence as corr

M_VIEWS, N_KEYPOINTS = 3, 10
SHAPE_DIMS = ("batch", "side", "d")
SHAPES = ",".join(f"{b}x{s}x{d}" for b in (1, 8) for s in (28, 56) for d in (64, 128))
PRECISION_SHAPES = "1x28x64,1x56x128,8x56x128"
BREAKDOWN_SHAPE = (1, 28, 64)   # its result key, breakdown_b1_28_d64, names it
# Longer than OpenBLAS's busy-wait after a call (2^28 cycles by default, ~0.1 s).
BLAS_SPIN_PAUSE_S = 0.5
TORCH_SCRIPT = Path(__file__).resolve().parent / "peers" / "correspondence_torch.py"


def make_inputs(b: int, size: int, d: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(B, size, size, d) query maps and (m, N, d) keypoint descriptors, unit norm."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((b, size, size, d)).astype(np.float32)
    kd = rng.standard_normal((M_VIEWS, N_KEYPOINTS, d)).astype(np.float32)
    return (q / np.linalg.norm(q, axis=-1, keepdims=True),
            kd / np.linalg.norm(kd, axis=-1, keepdims=True))


def reference64(q: np.ndarray, kd: np.ndarray, temperature: float) -> np.ndarray:
    """The float64 NumPy maps every implementation is checked against (to 1e-5)."""
    return correspondence_maps_numpy(q.astype(np.float64), kd.astype(np.float64),
                                     temperature=temperature)


def gemm_rate_flops(n: int = 2048, repeat: int = 10) -> float:
    """Float32 FLOP/s of a large square JAX matmul: the fastest of ``repeat`` calls.

    The fastest call, not the median: the floor is what the machine can do, and other
    processes on a shared machine only ever slow a call down.
    """
    a = jnp.asarray(np.random.default_rng(1).standard_normal((n, n)), jnp.float32)
    mm = jax.jit(jnp.matmul)
    mm(a, a).block_until_ready()
    us = min(timed_once_us(lambda: mm(a, a).block_until_ready()) for _ in range(repeat))
    return 2.0 * n ** 3 / (us * 1e-6)


def time_jax(q: np.ndarray, kd: np.ndarray, temperature: float, *, reference: bool = False,
             **timing: Any) -> tuple[float, float, np.ndarray]:
    """(compile_us, steady_us, output) of a fresh ``jax.jit`` of the fast (or reference) path."""
    maps_fn = corr.correspondence_maps_reference if reference else corr.correspondence_maps
    fn = jax.jit(functools.partial(maps_fn, temperature=temperature))
    qj, kdj = jnp.asarray(q), jnp.asarray(kd)
    compile_us = timed_once_us(lambda: fn(qj, kdj).block_until_ready())
    steady = median_us(lambda: fn(qj, kdj).block_until_ready(), **timing)
    return compile_us, steady, np.asarray(fn(qj, kdj))


def maps_bfloat16(query_maps: jax.Array, keypoint_desc: jax.Array, temperature: float
                  ) -> jax.Array:
    """The fast path's arithmetic with bfloat16 GEMM inputs and float32 accumulation (the
    issue's ``precision`` option, measured here and not offered by the library)."""
    b, h, w, d = query_maps.shape
    c = keypoint_desc.shape[0] * keypoint_desc.shape[1]
    scores = jnp.dot(query_maps.reshape(b * h * w, d).astype(jnp.bfloat16),
                     keypoint_desc.reshape(c, d).T.astype(jnp.bfloat16),
                     preferred_element_type=jnp.float32)
    logits = jax.nn.relu(scores).reshape(b, h * w, c) / temperature
    e = jnp.exp(logits - 1.0 / temperature)
    return (e / jnp.sum(e, axis=1, keepdims=True)).reshape(b, h, w, c)


def precision_sweep(inputs: list[tuple[np.ndarray, np.ndarray]], cases: list[tuple],
                    temperature: float, rounds: int, **timing: Any) -> list[dict]:
    """float32 vs bfloat16-input maps: median time over rounds and error against float64."""
    fns = {"float32": jax.jit(functools.partial(corr.correspondence_maps,
                                                temperature=temperature)),
           "bfloat16": jax.jit(functools.partial(maps_bfloat16, temperature=temperature))}
    rows = []
    for (b, s, d), (q, kd) in zip(cases, inputs):
        qj, kdj = jnp.asarray(q), jnp.asarray(kd)
        ref = reference64(q, kd, temperature)
        row: dict[str, Any] = {"case": f"B={b} {s}x{s} d={d}"}
        times: dict[str, list[float]] = {k: [] for k in fns}
        for _ in range(rounds):
            for name, fn in fns.items():
                fn(qj, kdj).block_until_ready()
                times[name].append(median_us(lambda: fn(qj, kdj).block_until_ready(), **timing))
        for name, fn in fns.items():
            err = np.abs(np.asarray(fn(qj, kdj), np.float64) - ref)
            row[f"{name}_us"] = float(np.median(times[name]))
            row[f"{name}_max_abs_err"] = float(err.max())
            # relative to each map's peak: what moves a soft-argmax or the pose network's input
            row[f"{name}_max_err_over_peak"] = float(
                (err / ref.max(axis=(1, 2), keepdims=True)).max())
        row["bfloat16_over_float32"] = row["bfloat16_us"] / row["float32_us"]
        rows.append(row)
    return rows


def _padded_keypoints(kd: jax.Array) -> jax.Array:
    c, d = kd.shape[0] * kd.shape[1], kd.shape[-1]
    return jnp.pad(kd.reshape(c, d), ((0, -c % corr._LANES), (0, 0)))


def _gemm_only(q: jax.Array, kd: jax.Array) -> jax.Array:
    b, h, w, d = q.shape
    return jnp.dot(q.reshape(b * h * w, d), _padded_keypoints(kd).T)


def _gemm_softmax(q: jax.Array, kd: jax.Array, temperature: float) -> jax.Array:
    """The fast path without its last step (the slice of the padded channels)."""
    b, h, w, _ = q.shape
    logits = jax.nn.relu(_gemm_only(q, kd)).reshape(b, h * w, -1) / temperature
    e = jnp.exp(logits - 1.0 / temperature)
    return e / jnp.sum(e, axis=1, keepdims=True)


def breakdown(q: np.ndarray, kd: np.ndarray, temperature: float, rounds: int,
              **timing: Any) -> dict[str, float]:
    """Where the time of one small call goes: nested programs, each a prefix of the fast
    path, timed interleaved (wall and process CPU microseconds, medians over rounds).

    ``dispatch``: a jitted ``kd + 1`` (call, launch, one tiny thunk, result); ``gemm``: the
    padded (B*h*w, d) x (d, 32) dot alone; ``gemm_softmax``: plus the fused relu / softmax;
    ``full``: ``correspondence_maps`` (plus the slice to m*N channels).
    """
    qj, kdj = jnp.asarray(q), jnp.asarray(kd)
    fns = {"dispatch": jax.jit(lambda q, kd: kd + 1.0), "gemm": jax.jit(_gemm_only),
           "gemm_softmax": jax.jit(functools.partial(_gemm_softmax, temperature=temperature)),
           "full": jax.jit(functools.partial(corr.correspondence_maps,
                                             temperature=temperature))}
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn(qj, kdj).block_until_ready()
    for _ in range(rounds):
        for name, fn in fns.items():
            w_us, c_us = median_wall_cpu_us(lambda: fn(qj, kdj).block_until_ready(), **timing)
            wall[name].append(w_us)
            cpu[name].append(c_us)
    out = {f"{k}_us": float(np.median(v)) for k, v in wall.items()}
    out.update({f"{k}_cpu_us": float(np.median(v)) for k, v in cpu.items()})
    return out


def temperature_sweep(size: int = 56, d: int = 128, smooth: float = 2.0) -> list[dict]:
    """Peak, effective cells (exp entropy) and mass near the match of one map vs temperature.

    The query is a Gaussian-smoothed random field of unit descriptors (neighbouring cells
    similar, as in a CNN's output); the keypoint descriptor is the field at one cell plus noise.
    """
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(0)
    field = gaussian_filter(rng.standard_normal((size, size, d)), sigma=(smooth, smooth, 0))
    field = (field / np.linalg.norm(field, axis=-1, keepdims=True)).astype(np.float32)
    i, j = size // 3, size // 2
    kd = field[i, j] + 0.3 * rng.standard_normal(d).astype(np.float32) / np.sqrt(d)
    kd = (kd / np.linalg.norm(kd)).astype(np.float32)
    yy, xx = np.mgrid[:size, :size]
    near = (yy - i) ** 2 + (xx - j) ** 2 <= 4
    rows = []
    for t in (1.0, 0.5, 0.2, 0.1, 0.07, 0.05, 0.03, 0.01):
        c = np.asarray(corr.pair_correspondence(field, kd[None], temperature=t))[..., 0]
        entropy = -np.sum(c * np.log(np.maximum(c, 1e-30)))
        rows.append({"temperature": t, "peak": float(c.max()),
                     "effective_cells": float(np.exp(entropy)),
                     "mass_within_2_cells": float(c[near].sum()),
                     "peak_at_match": bool(np.unravel_index(c.argmax(), c.shape) == (i, j))})
    return rows


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """This benchmark's flags (``bench_flags``: defined only when it runs as a command)."""
    fv = flag_values
    flags.DEFINE_bool("quick", False, "Fewer repeats (< 60 s).", flag_values=fv)
    flags.DEFINE_integer("rounds", None, "Repeat everything (interleaved), report medians "
                         "(default 2 with --quick, else 5).", flag_values=fv)
    flags.DEFINE_bool("no_torch", False, "Skip the PyTorch peer.", flag_values=fv)
    flags.DEFINE_bool("sync_dispatch", False, "jax_cpu_enable_async_dispatch=False (calls run "
                      "on this thread).", flag_values=fv)
    flags.DEFINE_bool("no_precision", False, "Skip the bfloat16 precision sweep.",
                      flag_values=fv)
    bench_flags.define_shapes("shapes", SHAPES, "The cases: batch x map side x descriptor dim d.",
                          SHAPE_DIMS, fv)
    bench_flags.define_shapes("precision_shapes", PRECISION_SHAPES, "The cases of the bfloat16 "
                          "precision sweep: batch x map side x d.", SHAPE_DIMS, fv)
    bench_flags.define_output_flags("correspondence", fv)
    bench_flags.define_old_spellings(fv, "no_torch", "sync_dispatch", "no_precision")
    flags.adopt_module_key_flags(bench_flags, flag_values=fv)
    flags.adopt_module_key_flags(cli, flag_values=fv)  # --verbose in --help


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    args = flags.FLAGS
    check_outputs("correspondence", args.output, args.record)
    if args.sync_dispatch:   # before the CPU client exists (nothing has run on it yet)
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    load_start = os.getloadavg()
    rounds = args.rounds or (2 if args.quick else 5)
    timing = dict(warmup=3, repeat=15) if args.quick else dict(warmup=5, repeat=60)
    # The cores this process may run on (``taskset`` narrows them); torch gets as many threads.
    threads = len(os.sched_getaffinity(0))
    temperature = corr.DEFAULT_TEMPERATURE
    cases = list(args.shapes)
    inputs = [make_inputs(*c, seed=k) for k, c in enumerate(cases)]
    use_torch = not args.no_torch and torch_python() is not None
    # As in benchmarks/train_step.py: torch's OpenMP threads spin at barriers, which on a shared
    # (oversubscribed) machine makes it many times slower; passive waiting is its best setting.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

    per_round: dict[tuple[int, str], list[float]] = {}
    compile_us: dict[int, float] = {}
    rates = []

    def keep(i: int, impl: str, us: float) -> None:
        per_round.setdefault((i, impl), []).append(us)

    for _ in range(rounds):
        rates.append(gemm_rate_flops())
        # JAX first, NumPy after, then a pause: NumPy's OpenBLAS worker threads keep spinning
        # on both cores for a while after each call, and timed before a JAX case they made it
        # up to 1.4x slower (measured 2026-12-21: B=8 56x56 d=64, 2.06 -> 1.52 ms).
        jax_outputs = []
        for i, (q, kd) in enumerate(inputs):
            c_us, us, out_jax = time_jax(q, kd, temperature, **timing)
            compile_us.setdefault(i, c_us)
            keep(i, "jax", us)
            keep(i, "jax_reference", time_jax(q, kd, temperature, reference=True, **timing)[1])
            jax_outputs.append(out_jax)
        for i, (q, kd) in enumerate(inputs):   # the float64 checks use OpenBLAS too
            keep(i, "numpy", median_us(
                lambda: correspondence_maps_numpy(q, kd, temperature=temperature), **timing))
            ref = reference64(q, kd, temperature)
            np.testing.assert_allclose(jax_outputs[i], ref, atol=1e-5, err_msg=f"jax {cases[i]}")
            np.testing.assert_allclose(correspondence_maps_numpy(q, kd, temperature=temperature),
                                       ref, atol=1e-5, err_msg=f"numpy {cases[i]}")
        time.sleep(BLAS_SPIN_PAUSE_S)
        if use_torch:
            feeds = {}
            for i, (q, kd) in enumerate(inputs):
                feeds[f"q_{i}"] = np.ascontiguousarray(q.transpose(0, 3, 1, 2))
                feeds[f"kd_{i}"] = kd
            res = run_torch_script(TORCH_SCRIPT, feeds, dict(temperature=temperature,
                                                             threads=threads, **timing))
            for i, (q, kd) in enumerate(inputs):
                keep(i, "torch", float(res[f"us_{i}"]))
                out_t = res[f"out_{i}"].transpose(0, 2, 3, 1)
                np.testing.assert_allclose(out_t, reference64(q, kd, temperature), atol=1e-5,
                                           err_msg=f"torch {cases[i]}")

    def med(i: int, impl: str) -> float | None:
        v = per_round.get((i, impl))
        return None if v is None else float(np.median(v))

    rate = max(rates)
    rows = []
    for i, (b, s, d) in enumerate(cases):
        flops = 2.0 * b * s * s * d * M_VIEWS * N_KEYPOINTS
        floor = flops / rate * 1e6
        jax_us, torch_us = med(i, "jax"), med(i, "torch")
        ratio = None if torch_us is None else float(np.median(
            np.asarray(per_round[i, "jax"]) / np.asarray(per_round[i, "torch"])))
        rows.append({"case": f"B={b} {s}x{s} d={d}", "jax_us": jax_us, "torch_us": torch_us,
                     "numpy_us": med(i, "numpy"), "floor_us": floor,
                     "jax_over_torch": ratio, "jax_over_floor": jax_us / floor,
                     "compile_us": compile_us[i],
                     "jax_rounds_us": per_round[i, "jax"],
                     "torch_rounds_us": per_round.get((i, "torch"))})
    print(format_table([{k: v for k, v in r.items() if not k.endswith("rounds_us")}
                        for r in rows]))
    print("vmap reference path, us: " + ", ".join(
        f"{r['case']}: {med(i, 'jax_reference'):.0f}" for i, r in enumerate(rows)))
    print(f"GEMM rate {rate / 1e9:.0f} GFLOP/s (2048^2 float32 jnp.matmul), {threads} threads, "
          f"{rounds} round(s), m={M_VIEWS} N={N_KEYPOINTS} T={temperature}, "
          f"async dispatch {not args.sync_dispatch}, load {load_start} -> {os.getloadavg()}")
    precision = []
    if not args.no_precision:
        chosen = list(args.precision_shapes)
        precision = precision_sweep([inputs[cases.index(c)] if c in cases else
                                     make_inputs(*c, seed=len(cases) + k)
                                     for k, c in enumerate(chosen)],
                                    chosen, temperature, rounds, **timing)
        print(format_table(precision))
    small = (inputs[cases.index(BREAKDOWN_SHAPE)] if BREAKDOWN_SHAPE in cases
             else make_inputs(*BREAKDOWN_SHAPE, seed=len(cases)))
    split = breakdown(*small, temperature, max(rounds, 3),
                      **{**timing, "repeat": max(timing["repeat"], 100)})
    print("B=1 28x28 d=64 breakdown (wall / CPU us): " + ", ".join(
        f"{k}: {split[k + '_us']:.0f} / {split[k + '_cpu_us']:.0f}"
        for k in ("dispatch", "gemm", "gemm_softmax", "full")))
    sweep = temperature_sweep()
    print(format_table(sweep))
    extra = {
        "gemm_gflops": rate / 1e9, "threads": threads, "rounds": rounds,
        "m": M_VIEWS, "N": N_KEYPOINTS, "temperature": temperature,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "async_dispatch": not args.sync_dispatch,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "load_average_start": load_start, "load_average": os.getloadavg(),
        "reference_path_us": {r["case"]: med(i, "jax_reference") for i, r in enumerate(rows)},
        "precision_sweep": precision,
        "breakdown_b1_28_d64": split,
        "temperature_sweep": sweep}
    for path in write_results("correspondence", rows, extra=extra, output=args.output,
                              record=args.record):
        print(f"wrote {path}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
