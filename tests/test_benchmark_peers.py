"""Benchmark plumbing (no timing asserted): the PyTorch train-step peer builds the same
architecture as the JAX models, and the benchmarks' flags, shape lists and rows work."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from absl import app, flags

from benchmarks import conv_grad as conv_bench
from benchmarks import correspondence as corr_bench
from benchmarks import bench_flags
from benchmarks import inference as inference_bench
from benchmarks import train_step as bench
from benchmarks.peers.subprocess_peer import torch_python
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.model_config import pose_bins

needs_torch = pytest.mark.skipif(torch_python() is None,
                                 reason=".venv-torch/bin/python not found (run `make torch-env`)")


def tiny(name: str, **overrides) -> bench.Case:
    """A registered case at 32 px and batch 2 (the architecture is the preset's)."""
    return dataclasses.replace(bench.CASES[name], **{"image_size": 32, "batch": 2, **overrides})


@needs_torch
@pytest.mark.parametrize("name", ["descriptor_cpu", "descriptor_paper", "pose_cpu"])
def test_torch_peer_has_the_jax_architecture(name):
    case = tiny(name)
    config = bench.case_config(case)
    batch = bench.make_batch(case, config)
    out = bench.run_torch(case, config, batch, mode="describe")
    model = bench.build_jax(case, config)[0]
    jax_counts = bench.param_counts(model)
    torch_counts = {k[len("params_"):]: int(v) for k, v in out.items()
                    if k.startswith("params_")}
    assert torch_counts == jax_counts                       # exact, module by module
    s = DescriptorEncoder.output_size(32)
    assert tuple(out["desc_shape"]) == (1, s, s, int(config.model.encoder.descriptor_dim))
    if case.stage == "pose":
        for head, bins in zip(("azimuth", "elevation", "tilt"), pose_bins(config)):
            assert tuple(out[f"logits_shape_{head}"]) == (2, bins.num_bins)


REPO = Path(__file__).resolve().parents[1]


def options(module, *argv):
    return module.options(bench_flags.parse_flags(module.define_flags, argv))


def test_train_step_flags_quick_sizes_and_errors():
    args = options(bench, "--quick")
    assert [c.name for c in args.case_list] == list(bench.QUICK_CASES)
    assert not args.split and args.rounds == 1
    full = options(bench)
    assert {c.name for c in full.case_list} == set(bench.CASES) and full.split
    assert full.case_list == list(bench.CASES.values())    # each case as registered
    # The spelling of the recorded commands: a space before the value, hyphens.
    recorded = options(bench, "--cases", "descriptor_paper", "--compare-layers", "--rounds", "2")
    assert [c.name for c in recorded.case_list] == ["descriptor_paper"]
    assert recorded.compare_layers and recorded.rounds == 2
    sized = options(bench, "--cases=descriptor_paper", "--batch=2", "--image_size=32")
    assert sized.case_list == [tiny("descriptor_paper")] and sized.case_list[0].templates == 3
    assert sized.overrides == ["--batch=2", "--image_size=32"]   # passed to --xla_sweep's runs
    with pytest.raises(app.UsageError, match="descriptor_gpu"):
        options(bench, "--cases=descriptor_gpu")


def test_case_timing_caps_repeats():
    timing = {"warmup": 3, "repeat": 10}
    assert bench.case_timing(bench.CASES["descriptor_cpu"], timing) == timing
    assert bench.case_timing(bench.CASES["descriptor_paper"], timing) == {"warmup": 1,
                                                                         "repeat": 3}


def test_make_batch_pairs_images_with_templates():
    case = tiny("descriptor_paper", templates=3, batch=8)
    batch = bench.make_batch(case, bench.case_config(case))
    assert batch["image1"].shape == (8, 32, 32, 3) and batch["image2"].shape == (3, 32, 32, 3)
    np.testing.assert_array_equal(batch["pair"], [0, 1, 2, 0, 1, 2, 0, 1])
    assert batch["points1"].shape == (8, 130, 2) and batch["valid"].shape == (8, 130)


def test_rows_from_timings():
    jax_t = {"compile_us": 5e6, "step_us": 300.0, "forward_us": 100.0, "grad_us": 280.0}
    torch_t = {"step_us": 600.0}
    row = bench.make_row("c", jax_t, torch_t, {"step_us": 400.0})
    assert row["jax_over_torch"] == pytest.approx(0.5)
    assert row["jax_over_best_torch"] == pytest.approx(0.75)
    assert bench.make_row("c", jax_t, None)["jax_over_torch"] is None
    split = bench.split_row("c", "jax", jax_t)
    assert (split["forward_us"], split["backward_us"], split["optimizer_us"]) == (100.0, 180.0,
                                                                                  20.0)


@needs_torch
def test_tiny_case_end_to_end():
    # One real timed step per implementation (values not asserted, only their consistency).
    case = tiny("descriptor_cpu")
    config = bench.case_config(case)
    batch = bench.make_batch(case, config)
    jax_t = bench.time_jax(case, config, batch, split=False, warmup=0, repeat=1)
    torch_t = bench.run_torch(case, config, batch, split=True, warmup=0, repeat=1)
    assert np.isfinite(float(torch_t["loss"])) and float(torch_t["loss"]) > 0
    row = bench.make_row(case.name, jax_t, torch_t)
    assert row["jax_us"] > 0 and row["torch_us"] > 0
    assert set(bench.split_row(case.name, "torch", torch_t)) >= {"forward_us", "backward_us"}


def test_inference_rows_and_cases():
    t = {"cached_us": 10_000.0, "uncached_us": 35_000.0, "encoder_us": 4_000.0}
    row = inference_bench.make_row("x", "batch", 8, 3, 96, t)
    assert row["speedup"] == pytest.approx(3.5)
    assert row["per_image_ms"] == pytest.approx(1.25)
    assert row["images_per_s"] == pytest.approx(800.0)
    assert row["maps_and_pose_us"] == pytest.approx(6_000.0)
    quick, full = inference_bench.case_list(True), inference_bench.case_list(False)
    assert set(quick) < set(full) and len(set(full)) == len(full)
    assert {m for _, b, m, s in full if b == 1 and s == 96} == set(range(1, 8))
    assert {s for _, b, m, s in full if b == 1 and m == 3} == {96, 128, 160, 192, 224}
    with pytest.raises(ValueError, match="num_views"):
        inference_bench.make_config(0, 96)


def test_chosen_shape_lists_are_honoured():
    default = bench_flags.parse_flags(corr_bench.define_flags, [])
    assert default.shapes == [(b, s, d) for b in (1, 8) for s in (28, 56) for d in (64, 128)]
    assert default.precision_shapes == [(1, 28, 64), (1, 56, 128), (8, 56, 128)]
    chosen = bench_flags.parse_flags(corr_bench.define_flags, ["--shapes=8x56x64,16x28x64"])
    assert chosen.shapes == [(8, 56, 64), (16, 28, 64)]
    assert chosen["shapes"].serialize() == "--shapes=8x56x64,16x28x64"

    assert options(inference_bench).cases == inference_bench.case_list(False)
    assert options(inference_bench, "--quick").cases == [("batch", 1, 3, 96), ("batch", 8, 3, 96)]
    assert options(inference_bench, "--shapes=2x1x32,1x5x96").cases == [
        ("other", 2, 1, 32), ("views", 1, 5, 96)]

    # conv_grad end to end at two tiny shapes: the rows are those shapes, the paper's names kept.
    fv = bench_flags.parse_flags(conv_bench.define_flags, ["--shapes=2x8x3x4x3/2",
                                                       "--stn_shapes=1x6x4x4x3"])
    cases, stn_cases = conv_bench.case_lists(False, fv.shapes, fv.stn_shapes)
    rows = [conv_bench.conv_row(c, rounds=1) for c in cases]
    rows += [conv_bench.stn_row(c, rounds=1) for c in stn_cases]
    assert [r["case"] for r in rows] == ["conv 3x3/2 3->4 8px B=2", "conv STN 3x3 4->4 6px B=1"]
    assert all(r["forward_ms"] > 0 for r in rows[:1]) and rows[1]["fast_ms"] > 0
    defaults = conv_bench.case_lists(False)
    assert [c[0] for c in defaults[0]] == ["conv3 3x3 64->192 56px B=11",
                                           "conv1 7x7/2 3->64 224px B=11"]
    assert defaults[0][1][1:] == (11, 224, 3, 64, 7, 2, 3)


@pytest.mark.parametrize("value, message", [
    ("8x56", "shape '8x56' is not batch x side x d (positive integers, e.g. 1x28x64)"),
    ("8x0x64", "shape '8x0x64' is not batch x side x d"),
    ("8x56x64,8x56x64", "shape(s) 8x56x64 given twice"),
    ("", "give at least one shape"),
])
def test_a_malformed_shape_list_is_refused(value, message):
    with pytest.raises(flags.IllegalFlagValueError) as err:
        bench_flags.parse_flags(corr_bench.define_flags, [f"--shapes={value}"])
    assert str(err.value).startswith(f"flag --shapes={value}: ") and message in str(err.value)


def test_a_malformed_shape_list_ends_the_command_in_one_line(tmp_path):
    out = tmp_path / "c.json"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.correspondence", "--shapes=8x56",
                           f"--output={out}"], cwd=REPO, capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == ("correspondence: error: flag --shapes=8x56: shape '8x56' is not "
                           "batch x side x d (positive integers, e.g. 1x28x64)\n")
    assert not out.exists()
