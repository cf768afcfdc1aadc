"""Benchmark plumbing (no timing asserted): the PyTorch train-step peer builds the same
architecture as the JAX models, and the benchmarks' argument parsing and rows work."""

import dataclasses

import numpy as np
import pytest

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


def test_parse_args_quick_and_errors():
    args = bench.parse_args(["--quick"])
    assert [c.name for c in args.case_list] == list(bench.QUICK_CASES)
    assert not args.split and args.rounds == 1
    full = bench.parse_args([])
    assert {c.name for c in full.case_list} == set(bench.CASES) and full.split
    assert [c.name for c in bench.parse_args(["--cases", "pose_cpu"]).case_list] == ["pose_cpu"]
    with pytest.raises(SystemExit):
        bench.parse_args(["--cases", "descriptor_gpu"])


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
