"""A model's fit to its own training images beside held-out ones (experiments.analyze fit)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mvkp_jax.analysis import fit_gap as fit_gap_plan
from mvkp_jax import bootstrap

ROOT = Path(__file__).resolve().parents[1]


def test_sample_indices_are_a_seeded_sorted_sample_without_replacement():
    idx = fit_gap_plan.sample_indices(100, 30, seed=3)
    assert idx.size == 30 and np.unique(idx).size == 30 and np.all(np.diff(idx) > 0)
    assert idx.min() >= 0 and idx.max() < 100
    np.testing.assert_array_equal(idx, fit_gap_plan.sample_indices(100, 30, seed=3))
    assert not np.array_equal(idx, fit_gap_plan.sample_indices(100, 30, seed=4))
    np.testing.assert_array_equal(fit_gap_plan.sample_indices(5, 30, seed=0), np.arange(5))
    with pytest.raises(ValueError, match=">= 1"):
        fit_gap_plan.sample_indices(5, 0, seed=0)


def _split(offsets, views=2, seed=0):
    """Images whose pixel [0, 0, 0] is their index, true angles at zero elevation and tilt,
    and the azimuth offset of each prediction (the geodesic error then equals it)."""
    n = len(offsets)
    images = np.zeros((n, 2, 2, 3), np.float32)
    images[:, 0, 0, 0] = np.arange(n)
    angles = np.stack([np.random.default_rng(seed).uniform(0, 360, n), np.zeros(n),
                       np.zeros(n)], -1)
    return {"image": images, "angles": angles, "instance": np.arange(n) // views,
            "offset": np.asarray(offsets, float)}


def test_score_splits_by_hand():
    splits = {"train": _split([5, 10, 50, 95, 20, 25, 170, 3, 8, 12]),
              "test": _split([40, 100, 5, 180, 60, 20], seed=1)}
    current = {}

    def load(name):
        current["split"] = splits[name]
        return splits[name]

    def predict(images):
        s = current["split"]
        idx = images[:, 0, 0, 0].astype(int)
        pred = s["angles"][idx].copy()
        pred[:, 0] += s["offset"][idx]
        return {"angles": pred}

    got = fit_gap_plan.score_splits(predict, load, ["train", "test"], sample_size=6, seed=0)
    idx = fit_gap_plan.sample_indices(10, 6, seed=0)
    train_err = splits["train"]["offset"][idx]
    r = got["train"]
    assert r["n"] == 6 and r["n_objects"] == np.unique(idx // 2).size
    assert r["metrics"]["acc_pi_6"] == pytest.approx(np.mean(train_err < 30))
    assert r["metrics"]["med_err"] == pytest.approx(np.median(train_err), abs=1e-6)
    test_err = splits["test"]["offset"]
    assert got["test"]["n"] == 6 and got["test"]["metrics"]["acc_pi_6"] == pytest.approx(2 / 6)
    # test (true azimuths 184, 342, 52, 342, 112, 152): 40 near, 100 an exact quarter turn
    # (pred 82, twin 198), 60 another quarter turn (pred 172, twin 68), 180 an exact half turn
    # (pred 162, twin 198), 5 and 20 correct
    modes = dict(got["test"]["error_modes"])
    modes.pop("chance")
    assert modes == pytest.approx(
        {"n": 6, "correct": 2 / 6, "failed_near": 1 / 6, "failed_depth_reversal": 0.0,
         "failed_quarter_exact": 1 / 6, "failed_quarter_other": 1 / 6,
         "failed_half_exact": 1 / 6, "failed_half_other": 0.0, "whole_turn": 2 / 6})
    want = bootstrap.independent_difference(train_err, test_err, groups_a=idx // 2,
                                            groups_b=np.arange(6) // 2)["acc_pi_6"]
    d = r["minus_last"]["acc_pi_6"]
    assert d["difference"] == pytest.approx(np.mean(train_err < 30) - 2 / 6)
    assert (d["low"], d["high"]) == pytest.approx((want["low"], want["high"]))
    assert "minus_last" not in got["test"]
    table = fit_gap_plan.format_table({"run": got})
    assert "| run | test | 6 (3) | 0.333 [" in table and "| 0.333 | 0.167 (" in table
    assert "predictions" not in got["test"]
    kept = fit_gap_plan.score_splits(predict, load, ["test"], sample_size=6,
                                     keep_predictions=True)["test"]["predictions"]
    np.testing.assert_array_equal(kept["index"], np.arange(6))
    np.testing.assert_allclose(kept["error_deg"], test_err, atol=1e-6)


def test_score_splits_refuses_empty_input():
    with pytest.raises(ValueError, match="at least one split"):
        fit_gap_plan.score_splits(None, None, [], sample_size=4)
    empty = {"image": np.zeros((0, 2, 2, 3)), "angles": np.zeros((0, 3))}
    with pytest.raises(ValueError, match="'val' has no images"):
        fit_gap_plan.score_splits(None, lambda s: empty, ["val"], sample_size=4)


@pytest.mark.parametrize("args, message", [
    (["--splits=train,bogus"], "--splits must name distinct splits"),
    (["--splits=test,test"], "--splits must name distinct splits"),
    (["--workdirs=/nonexistent/run"], "is not a directory"),
])
def test_cli_refuses_bad_flags_in_one_line(tmp_path, args, message):
    cmd = [sys.executable, "-m", "experiments.analyze", "fit", f"--workdirs={tmp_path}",
           f"--output={tmp_path / 'f.md'}", *args]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and message in run.stderr, run.stderr[-2000:]
    assert not (tmp_path / "f.md").exists()
