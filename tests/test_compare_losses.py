"""The loss comparison on the smoke config: every built-in loss works from the command line
with its own defaults, a research loss is taken by import path, and the table is written."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mvkp_jax.sweeps import descriptor_table as compare_plan
from mvkp_jax import losses

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(losses.LOSSES))
def test_every_builtin_loss_binds_its_config_section(name):
    from experiments.configs import default

    config = default.get_config()
    config.descriptor.loss = name
    fn = losses.get_loss(name, **losses.loss_kwargs_from_config(config.descriptor))
    section = dict(config.descriptor.loss_kwargs[name])
    assert set(section) == set(losses.loss_defaults(name))  # every hyper-parameter, no other
    assert fn.keywords == {k: v for k, v in section.items() if v is not None}


def test_compare_writes_its_table_with_an_import_path_loss(tmp_path):
    cmd = [sys.executable, "-m", "experiments.sweep", "--plan=losses",
           "--config=experiments/configs/smoke.py", f"--workdir={tmp_path}",
           "--losses=infonce,tests.research.my_losses:nearest_far_hinge"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1200, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    table = (tmp_path / "table.md").read_text()
    assert "| infonce-skeleton |" in table and "| nearest_far_hinge-skeleton |" in table
    assert "nearest_far_hinge-skeleton minus" not in table  # differences are "<v> | ..." rows
    results = json.loads((tmp_path / "results.json").read_text())
    first = results["metrics"]["infonce-skeleton"]
    assert 0 <= first["pck_8"]["low"] <= first["pck_8"]["value"] <= first["pck_8"]["high"] <= 1
    diff = results["minus infonce-skeleton"]["nearest_far_hinge-skeleton"]["pck_8"]
    with np.load(tmp_path / "infonce-skeleton" / "descriptor_report" / "per_image.npz") as a, \
            np.load(tmp_path / "nearest_far_hinge-skeleton" / "descriptor_report"
                    / "per_image.npz") as b:
        want = (b["pck_8_hits"].sum() / b["pck_count"].sum()
                - a["pck_8_hits"].sum() / a["pck_count"].sum())
    assert diff["difference"] == pytest.approx(want)
    assert (tmp_path / "compare.png").stat().st_size > 0
    # the research loss really trained: its stage-1 logs carry its own aux metric
    rows = [json.loads(line) for line in
            (tmp_path / "nearest_far_hinge-skeleton" / "metrics.jsonl").read_text().splitlines()]
    assert any("hardest" in r for r in rows)
    assert "identity, nearest view" in table and "part identity" in table

    # Scoring the stage-1 workdir again from its checkpoint reproduces its report.
    report = tmp_path / "infonce-skeleton" / "descriptor_report" / "report.json"
    before = json.loads(report.read_text())
    report.unlink()
    run = subprocess.run([sys.executable, "-m", "experiments.evaluate", "--stage=descriptor",
                          f"--workdir={tmp_path / 'infonce-skeleton'}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=600, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    after = json.loads(report.read_text())
    assert after["pck_8"] == pytest.approx(before["pck_8"])
    assert after["confusion"] == before["confusion"]
    assert after["part_identity"] == pytest.approx(before["part_identity"])
    # The smoke set's shifted splits are scored too, each against the in-family test split.
    assert set(after["by_split"]) == {"test_ood", "test_appearance"}
    for split, summary in after["by_split"].items():
        assert summary["num_images"] > 0
        for name in ("pck_8", "keypoint_identity"):
            if after[name]["value"] > 0:
                assert summary[f"{name}_ratio"]["value"] == pytest.approx(
                    summary[name]["value"] / after[name]["value"])
        # Each split's per-image counts are written for paired comparisons across runs.
        with np.load(report.parent / f"per_image_{split}.npz") as arrays:
            assert len(arrays["pck_count"]) == summary["num_images"]
            assert arrays["pck_8_hits"].sum() / arrays["pck_count"].sum() == pytest.approx(
                summary["pck_8"]["value"])
    assert "| test_ood |" in (report.parent / "report.md").read_text()


def test_bad_import_path_fails_before_training(tmp_path):
    cmd = [sys.executable, "-m", "experiments.sweep", "--plan=losses",
           "--config=experiments/configs/smoke.py", f"--workdir={tmp_path}",
           "--losses=contrastive,tests.research.my_losses:no_such_loss"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 2
    assert "no_such_loss" in run.stderr and len(run.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_variant_names_are_folder_safe():
    assert compare_plan.variant_name("pkg.mod:my_loss", "dense") == "my_loss-dense"
    assert compare_plan.variant_name("contrastive", "skeleton") == "contrastive-skeleton"
