"""One k x k convolution's forward, input gradient and kernel gradient: XLA's own vs the GEMMs.

    python -m benchmarks.conv_grad [--quick] [--shapes=11x56x64x192x3] [--stn_shapes=...]

For the paper config's conv3 (3x3, 64 -> 192 channels, 56x56, batch 11 = 8 images + 3
templates) and conv1 (7x7 / 2, 3 -> 64, 224 px): XLA's forward (``lax.conv_general_dilated``),
its input gradient, its kernel gradient (backward-filter convolution), and the kernel gradient
of ``layers.conv2d`` (k*k GEMMs on strided slices) and of one im2col GEMM
(``conv_general_dilated_patches``), plus the whole backward in NCHW. Each checked equal to
XLA's kernel gradient; timed interleaved over ``--rounds``, wall and process-CPU medians.
``--shapes`` chooses the convolutions (batch x size x in x out x kernel, ``/stride`` after
it; padding kernel // 2), ``--stn_shapes`` the conv STN's (without a stride); ``--quick``
keeps the first of each default list. Writes ``--output`` (default
``runs/benchmarks/conv_grad.json``; ``--record``: also ``benchmarks/results/conv_grad.json``).

``STN_CASES`` time the conv spatial transformer's block (``ConvSTNBN``: forward and the
gradient of every parameter and the input) on its fast path (one GEMM on the untiled patches)
against the reference stride-k convolution over the tiled patch grid: inception_4a's 3x3
branch at the paper config (56x56, 96 -> 208) and at ``cpu_full`` (width 0.25, 24x24).
"""

from __future__ import annotations

import os
import statistics

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags

from benchmarks import bench_flags
from benchmarks.bench_flags import check_outputs
from benchmarks.harness import (
    format_table,
    median_wall_cpu_us,
    write_results,
)
from mvkp_jax import cli
from mvkp_jax.models import layers

CONV_DIMS = ("batch", "size", "in", "out", "kernel")
SHAPES = "11x56x64x192x3,11x224x3x64x7/2"   # the paper config's conv3 and conv1
STN_SHAPES = "11x56x96x208x3,16x24x24x52x3"
PAPER_LAYERS = {(11, 56, 64, 192, 3, 1): "conv3", (11, 224, 3, 64, 7, 2): "conv1"}


def conv_case(b: int, size: int, ci: int, co: int, k: int, stride: int) -> tuple:
    """(name, batch, size, in, out, kernel, stride, padding): "conv3 3x3 64->192 56px B=11"."""
    label = PAPER_LAYERS.get((b, size, ci, co, k, stride), "conv")
    step = f"/{stride}" if stride > 1 else ""
    return (f"{label} {k}x{k}{step} {ci}->{co} {size}px B={b}", b, size, ci, co, k, stride,
            k // 2)


def stn_case(b: int, size: int, ci: int, co: int, k: int) -> tuple:
    """(name, batch, size, in, out, kernel): "conv STN 3x3 96->208 56px B=11"."""
    return f"conv STN {k}x{k} {ci}->{co} {size}px B={b}", b, size, ci, co, k


def case_lists(quick: bool, shapes=None, stn_shapes=None) -> tuple[list[tuple], list[tuple]]:
    """The convolution and conv STN cases of ``shapes`` and ``stn_shapes`` (parsed flags);
    each None: its default list (``quick``: the first of it)."""
    keep = 1 if quick else None
    if shapes is None:
        shapes = bench_flags.ShapesParser(CONV_DIMS, SHAPES, stride=True).parse(SHAPES)[:keep]
    if stn_shapes is None:
        stn_shapes = bench_flags.ShapesParser(CONV_DIMS, STN_SHAPES).parse(STN_SHAPES)[:keep]
    return [conv_case(*s) for s in shapes], [stn_case(*s) for s in stn_shapes]


def stn_variants(b, size, ci, co, k):
    """{"fast", "reference"} -> jitted (params, x) -> gradients, and the inputs."""
    from flax import nnx

    from mvkp_jax.models.conv_stn import ConvSTNBN

    block = ConvSTNBN(ci, co, k, rngs=nnx.Rngs(0))
    rng = np.random.default_rng(0)
    block.loc.out.kernel[...] = jnp.asarray(rng.normal(0, 0.1, block.loc.out.kernel.shape),
                                            jnp.float32)
    graphdef, params, rest = nnx.split(block, nnx.Param, ...)
    x = jnp.asarray(rng.standard_normal((b, size, size, ci)), jnp.float32)
    g = jnp.asarray(rng.standard_normal((b, size, size, co)), jnp.float32)

    def grads(fast):
        return jax.jit(jax.grad(lambda p, x: jnp.sum(
            nnx.merge(graphdef, p, rest)(x, fast=fast) * g), argnums=(0, 1)))

    return {"fast": grads(True), "reference": grads(False)}, (params, x)


def _time_interleaved(fns, args, rounds):
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for key, fn in fns.items():
            w_us, c_us = median_wall_cpu_us(lambda: jax.block_until_ready(fn(*args)),
                                            warmup=1, repeat=5)
            wall[key].append(w_us)
            cpu[key].append(c_us)
    return wall, cpu


def variants(x, w, g, stride, pad):
    pads = ((pad, pad), (pad, pad))
    strides = (stride, stride)
    conv = lambda x, w: layers._conv(x, w, strides, pads)  # noqa: E731
    loss = lambda f: (lambda x, w: jnp.sum(f(x, w) * g))   # noqa: E731

    def nchw(x, w):
        y = jax.lax.conv_general_dilated(jnp.transpose(x, (0, 3, 1, 2)),
                                         jnp.transpose(w, (3, 2, 0, 1)), strides, pads,
                                         dimension_numbers=("NCHW", "OIHW", "NCHW"))
        return jnp.transpose(y, (0, 2, 3, 1))

    def im2col_dw(x, w):
        k, ci, co = w.shape[0], w.shape[2], w.shape[3]
        p = jax.lax.conv_general_dilated_patches(x, (k, k), strides, pads,
                                                 dimension_numbers=layers._CONV_DIMS)
        dw = jnp.einsum("bhwp,bhwo->po", p, g)
        return jnp.transpose(dw.reshape(ci, k, k, co), (1, 2, 0, 3))

    return {
        "forward": jax.jit(conv),
        "input_grad": jax.jit(jax.grad(loss(conv), argnums=0)),
        "kernel_grad_xla": jax.jit(jax.grad(loss(conv), argnums=1)),
        "kernel_grad_gemms": jax.jit(jax.grad(
            loss(lambda x, w: layers.conv2d(x, w, strides, pads)), argnums=1)),
        "kernel_grad_im2col": jax.jit(im2col_dw),
        "backward_nhwc": jax.jit(jax.grad(loss(conv), argnums=(0, 1))),
        "backward_nchw": jax.jit(jax.grad(loss(nchw), argnums=(0, 1))),
    }


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """This benchmark's flags (``bench_flags``: defined only when it runs as a command)."""
    fv = flag_values
    flags.DEFINE_bool("quick", False, "The first case of each list only, 2 rounds.",
                      flag_values=fv)
    flags.DEFINE_integer("rounds", None, "Interleaved timing rounds (default 2 with --quick, "
                         "else 3).", flag_values=fv)
    bench_flags.define_shapes("shapes", None, "The convolutions: batch x size x in x out x kernel, "
                          f"then /stride if not 1 (default {SHAPES}).", CONV_DIMS, fv,
                          example="11x224x3x64x7/2", stride=True)
    bench_flags.define_shapes("stn_shapes", None, "The conv STN blocks: batch x size x in x out x "
                          f"kernel (default {STN_SHAPES}).", CONV_DIMS, fv,
                          example="16x24x24x52x3")
    bench_flags.define_output_flags("conv_grad", fv)
    flags.adopt_module_key_flags(bench_flags, flag_values=fv)
    flags.adopt_module_key_flags(cli, flag_values=fv)  # --verbose in --help


def conv_row(case: tuple, rounds: int) -> dict[str, float | str]:
    """One ``conv_case``'s row: every variant checked, then timed (ms, wall and CPU)."""
    name, b, size, ci, co, k, stride, pad = case
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.standard_normal((b, size, size, ci)), jnp.float32)
    w = jnp.asarray(rng.standard_normal((k, k, ci, co)) * 0.05, jnp.float32)
    out = (size + 2 * pad - k) // stride + 1
    g = jnp.asarray(rng.standard_normal((b, out, out, co)), jnp.float32)
    fns = variants(x, w, g, stride, pad)
    ref = np.asarray(fns["kernel_grad_xla"](x, w))
    for key in ("kernel_grad_gemms", "kernel_grad_im2col"):
        np.testing.assert_allclose(np.asarray(fns[key](x, w)), ref, rtol=1e-3,
                                   atol=1e-3 * np.abs(ref).max(), err_msg=key)
    wall, cpu = _time_interleaved(fns, (x, w), rounds)
    row = {"case": name}
    row.update({f"{k}_ms": statistics.median(v) / 1e3 for k, v in wall.items()})
    row.update({f"{k}_cpu_ms": statistics.median(v) / 1e3 for k, v in cpu.items()})
    row["xla_over_gemms_cpu"] = row["kernel_grad_xla_cpu_ms"] / row["kernel_grad_gemms_cpu_ms"]
    return row


def stn_row(case: tuple, rounds: int) -> dict[str, float | str]:
    """One ``stn_case``'s row: the fast path checked against the reference, both timed."""
    name, b, size, ci, co, k = case
    fns, inputs = stn_variants(b, size, ci, co, k)
    for a, r in zip(jax.tree.leaves(fns["fast"](*inputs)),
                    jax.tree.leaves(fns["reference"](*inputs))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(r), rtol=1e-3,
                                   atol=1e-3 * max(float(np.abs(r).max()), 1e-6))
    wall, cpu = _time_interleaved(fns, inputs, rounds)
    row = {"case": name}
    row.update({f"{k}_ms": statistics.median(v) / 1e3 for k, v in wall.items()})
    row.update({f"{k}_cpu_ms": statistics.median(v) / 1e3 for k, v in cpu.items()})
    row["reference_over_fast"] = row["reference_ms"] / row["fast_ms"]
    return row


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    args = flags.FLAGS
    check_outputs("conv_grad", args.output, args.record)
    cases, stn_cases = case_lists(args.quick, args.shapes, args.stn_shapes)
    rounds = args.rounds or (2 if args.quick else 3)
    load_start = os.getloadavg()
    rows = []
    for case in cases:
        rows.append(conv_row(case, rounds))
        print(format_table([{k: v for k, v in rows[-1].items() if k.endswith("cpu_ms") or k in (
            "case", "xla_over_gemms_cpu")}]), flush=True)
    for case in stn_cases:
        rows.append(stn_row(case, rounds))
        print(format_table(rows[-1:]), flush=True)
    for path in write_results("conv_grad", rows, extra={
            "rounds": rounds, "load_average_start": load_start,
            "load_average": os.getloadavg()}, output=args.output, record=args.record):
        print(f"wrote {path}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
