"""The equal-wall-time capacity sweep: variant parsing, the step budget, the rate probe's
reading, and the command end to end on the smoke config."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mvkp_jax.sweeps import capacity as sweep_plan
from mvkp_jax.errors import UserError

ROOT = Path(__file__).resolve().parents[1]


def test_parse_variant_overrides_literals_and_time_factor():
    v = sweep_plan.parse_variant("wide:model.encoder.width=0.5,model.encoder.use_conv_stn=False,"
                                 "descriptor.loss=infonce,@time=2")
    assert v.name == "wide" and v.time_factor == 2.0
    assert v.overrides == {"model.encoder.width": 0.5, "model.encoder.use_conv_stn": False,
                           "descriptor.loss": "infonce"}
    assert sweep_plan.parse_variant("base") == sweep_plan.Variant("base", {}, 1.0)


@pytest.mark.parametrize("spec", [":a=1", "x:a", "x:=1", "x:@time=0", "x:@time=fast", "a b:c=1"])
def test_parse_variant_rejects_malformed_specs(spec):
    with pytest.raises(UserError):
        sweep_plan.parse_variant(spec)


def test_parse_variants_needs_unique_names():
    with pytest.raises(UserError, match="unique"):
        sweep_plan.parse_variants(["a", "a:x=1"])
    assert [v.name for v in sweep_plan.parse_variants(list(sweep_plan.DEFAULT_VARIANTS))][0] == \
        "base"


def test_equal_time_steps_scales_by_the_rate_ratio():
    # base: 800 steps at 10 steps/s = 80 s; a variant at 2.5 steps/s gets 200 steps in 80 s
    assert sweep_plan.equal_time_steps(800, 10.0, 2.5) == 200
    assert sweep_plan.equal_time_steps(800, 10.0, 10.0, time_factor=3) == 2400
    assert sweep_plan.equal_time_steps(800, 10.0, 0.001) == 1  # never zero steps
    with pytest.raises(ValueError):
        sweep_plan.equal_time_steps(800, 0.0, 1.0)


def test_steady_rate_skips_the_compiling_window_and_other_stages(tmp_path):
    path = tmp_path / "metrics.jsonl"
    rows = [{"step": 10, "stage": "descriptor", "steps_per_s": 0.5},  # compilation
            {"step": 20, "stage": "descriptor", "steps_per_s": 9.0},
            {"step": 30, "stage": "descriptor", "steps_per_s": 11.0},
            {"step": 40, "stage": "descriptor", "steps_per_s": 10.0},
            {"step": 40, "stage": "descriptor", "val_pck_8": 0.3},
            {"step": 10, "stage": "pose", "steps_per_s": 99.0}]
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    assert sweep_plan.steady_rate(tmp_path) == 10.0
    path.write_text(json.dumps(rows[0]) + "\n")
    with pytest.raises(UserError, match="probe longer"):
        sweep_plan.steady_rate(tmp_path)


# Over 30 s on 2 cores: the command end to end, in one process: two rate probes of 30 steps
# (the least it accepts) and three stage-1 trainings, each evaluated.
def test_sweep_command_writes_budget_and_table(tmp_path):
    cmd = [sys.executable, "-m", "experiments.sweep", "--plan=capacity",
           "--config=experiments/configs/smoke.py", f"--workdir={tmp_path}",
           "--probe_steps=30", "--variant=base", "--variant=no_stn:model.encoder.use_conv_stn=False",
           "--variant=base_x2:@time=2"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1200, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    budget = json.loads((tmp_path / "budget.json").read_text())
    base_steps = budget["base"]["steps"]
    rates = {k: v["steps_per_s"] for k, v in budget.items()}
    assert budget["base_x2"]["steps"] == 2 * base_steps  # same config, same probed rate
    assert budget["no_stn"]["steps"] == sweep_plan.equal_time_steps(
        base_steps, rates["base"], rates["no_stn"])
    assert budget["no_stn"]["encoder_parameters"] < budget["base"]["encoder_parameters"]
    # each variant trained exactly its budget
    for name, b in budget.items():
        stored = json.loads((tmp_path / name / "config.json").read_text())
        assert stored["descriptor"]["steps"] == b["steps"]
    table = (tmp_path / "table.md").read_text()
    assert "| no_stn |" in table and "minus base" in table
    assert "| no_stn | model.encoder.use_conv_stn=False |" in (tmp_path / "budget.md").read_text()


def test_summary_of_unpaired_variants_has_no_paired_differences(tmp_path):
    from mvkp_jax.sweeps import descriptor_table as compare_plan

    def result(v):
        cell = {"value": v, "low": v - 0.01, "high": v + 0.01}
        return {**{k: cell for k, *_ in compare_plan.METRICS[:4]},
                "view_distinctness_js_bits": 0.0, "num_images": 3}

    hits = {"pck_4_hits": [1, 0, 1], "pck_8_hits": [1, 1, 1], "pck_16_hits": [1, 1, 1],
            "pck_count": [2, 2, 2], "identity_hits": [1, 0, 0], "identity_count": [1, 1, 1]}
    results, per_image = {"a": result(0.5), "b": result(0.6)}, {"a": hits, "b": hits}
    unpaired = compare_plan.summarise(tmp_path, results, per_image, "t", paired=False)
    assert "No paired differences" in unpaired and "minus a" not in unpaired
    assert json.loads((tmp_path / "results.json").read_text())["minus a"] == {}
    paired = compare_plan.summarise(tmp_path, results, per_image, "t")
    assert "| b | +0.000 [+0.000, +0.000]" in paired  # same per-image hits: zero difference
