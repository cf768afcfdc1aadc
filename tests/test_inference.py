"""PoseEstimator on both kinds of workdir: one restore path, predict_files, the confidence."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

from mvkp_jax import image_files
from mvkp_jax.data.sources import prepare_data
from mvkp_jax.evaluation import load_predictions
from mvkp_jax.inference import OUTPUT_KEYS, PoseEstimator
from mvkp_jax.train.checkpoint import CheckpointError
from mvkp_jax.workdir import CALIBRATION_FILE


@pytest.fixture
def workdirs(smoke_trained, smoke_baseline_trained):
    """Trained and evaluated smoke workdirs (conftest, shared and read-only): {"method": the
    smoke config, "baseline": the baseline with 2 + 2 steps}."""
    return {"method": smoke_trained.workdir, "baseline": smoke_baseline_trained.workdir}


def _test_images(workdir):
    config = PoseEstimator.from_checkpoint(workdir).config
    return prepare_data(config, workdir).split_arrays("test")["image"]


@pytest.mark.parametrize("method", ["method", "baseline"])
def test_estimator_equals_what_evaluation_saved(workdirs, method):
    workdir = workdirs[method]
    estimator = PoseEstimator.from_checkpoint(workdir)
    assert estimator.method == method
    assert (estimator.template_desc is None) == (method == "baseline")
    saved = load_predictions(workdir)
    out = estimator.predict(_test_images(workdir))
    assert set(out) == set(OUTPUT_KEYS)
    pred = np.stack([out["azimuth"], out["elevation"], out["tilt"]], -1)
    np.testing.assert_allclose(pred, saved["predicted"], atol=1e-3)
    np.testing.assert_allclose(out["confidence"], saved["confidence"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(out["raw_confidence"], saved["raw_confidence"], rtol=1e-4,
                               atol=1e-6)
    # Evaluation calibrated the confidence on val for exactly this checkpoint.
    assert out["calibrated"].all()
    recorded = json.loads((workdir / CALIBRATION_FILE).read_text())
    assert recorded["checkpoint"] == estimator.checkpoint
    assert recorded["checkpoint"]["stage"] == {"method": "pose", "baseline": "baseline"}[method]
    report = json.loads((workdir / "report" / "report.json").read_text())
    assert report["confidence"]["calibrated"] and 0 <= report["confidence"]["ece"] <= 1
    assert "report/reliability.png" in report["plots"]


def test_a_workdir_with_neither_stage_gives_one_line(workdirs, tmp_path):
    shutil.copy(workdirs["method"] / "config.json", tmp_path / "config.json")
    shutil.copytree(workdirs["method"] / "checkpoints" / "descriptor",
                    tmp_path / "checkpoints" / "descriptor")  # stage 1 only
    with pytest.raises(CheckpointError, match="no trained pose model") as err:
        PoseEstimator.from_checkpoint(tmp_path)
    assert "\n" not in str(err.value) and "checkpoints/pose" in str(err.value)


def test_without_calibration_the_confidence_is_the_raw_score(workdirs, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(workdirs["baseline"], copy)
    images = _test_images(copy)[:3]
    (copy / CALIBRATION_FILE).unlink()
    out = PoseEstimator.from_checkpoint(copy).predict(images)
    assert not out["calibrated"].any()
    np.testing.assert_array_equal(out["confidence"], out["raw_confidence"])
    # A calibration fitted for another checkpoint is not applied either.
    record = json.loads((workdirs["baseline"] / CALIBRATION_FILE).read_text())
    record["checkpoint"]["step"] += 1
    (copy / CALIBRATION_FILE).write_text(json.dumps(record))
    assert not PoseEstimator.from_checkpoint(copy).predict(images)["calibrated"].any()
    # Nor is an unreadable one: a warning, and the raw score.
    (copy / CALIBRATION_FILE).write_text("{")
    assert not PoseEstimator.from_checkpoint(copy).predict(images)["calibrated"].any()


def _write_png(path, image):
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))


@pytest.mark.parametrize("method", ["method", "baseline"])
def test_predict_files_equals_predict_on_the_decoded_arrays(workdirs, method, tmp_path):
    estimator = PoseEstimator.from_checkpoint(workdirs[method])
    s = estimator.image_size
    crops = np.round(_test_images(workdirs[method])[:3] * 255).astype(np.uint8)
    paths = []
    for i, crop in enumerate(crops):
        paths.append(str(tmp_path / f"crop{i}.png"))
        _write_png(paths[-1], crop)
    # A larger photo with the third crop pasted at (13, 7), predicted through its box.
    canvas = np.full((3 * s, 2 * s, 3), 90, np.uint8)
    canvas[7:7 + s, 13:13 + s] = crops[2]
    _write_png(tmp_path / "photo.png", canvas)
    paths.append(str(tmp_path / "photo.png"))
    (tmp_path / "broken.png").write_bytes(b"not a png")
    paths.insert(1, str(tmp_path / "broken.png"))
    failures = []
    result = estimator.predict_files(paths, {"photo.png": [13, 7, 13 + s, 7 + s]},
                                     batch_size=2,
                                     on_error=lambda p, e: failures.append((p, str(e))))
    assert [p for p, _ in failures] == [str(tmp_path / "broken.png")]
    assert "not a decodable image" in failures[0][1]
    assert result["image"] == [p for p in paths if "broken" not in p]
    decoded = [image_files.read_image(p) for p in result["image"][:3]]
    direct = estimator.predict(decoded + [crops[2]])
    for key in ("azimuth", "elevation", "tilt", "confidence"):
        np.testing.assert_allclose(result[key], direct[key], atol=1e-4, err_msg=key)


def test_a_single_image_of_either_kind_is_one_prediction(workdirs):
    estimator = PoseEstimator.from_checkpoint(workdirs["baseline"])
    image = _test_images(workdirs["baseline"])[0]
    batch = estimator.predict(image[None])
    for single in (image, jnp.asarray(image)):
        out = estimator.predict(single)
        assert all(v.shape == (1,) for v in out.values()), {k: v.shape for k, v in out.items()}
        np.testing.assert_allclose(out["azimuth"], batch["azimuth"], atol=1e-4)


def test_a_tiny_image_is_refused(workdirs, tmp_path):
    estimator = PoseEstimator.from_checkpoint(workdirs["baseline"])
    with pytest.raises(ValueError, match=r"image 0: 1x1 pixels is below the 16-pixel"):
        estimator.predict(np.zeros((1, 1, 3), np.uint8))
    _write_png(tmp_path / "dot.png", np.zeros((1, 1, 3), np.uint8))
    with pytest.raises(image_files.ImageError, match=r"dot.png: 1x1 pixels"):
        estimator.predict_files([tmp_path / "dot.png"])
    # A box below the minimum is refused too, even in a large image.
    _write_png(tmp_path / "big.png", np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(image_files.ImageError, match=r"big.png: 8x8 pixels"):
        estimator.predict_files([tmp_path / "big.png"], {"big.png": [0, 0, 8, 8]})


def test_selective_gain_by_hand():
    from mvkp_jax.analysis.flip import selective_gain

    errors = np.array([10.0, 50.0, 20.0, 40.0])  # half within 30 degrees
    assert selective_gain(errors, np.array([0.9, 0.1, 0.8, 0.2])) == pytest.approx(0.5)
    assert selective_gain(errors, np.array([0.9, 0.8, 0.1, 0.2])) == pytest.approx(0.0)
    assert selective_gain(errors, np.array([0.1, 0.9, 0.2, 0.8])) == pytest.approx(-0.5)


def test_flip_gain_scores_both_settings_and_writes_nothing(workdirs):
    from mvkp_jax.analysis.flip import compare_workdir
    from mvkp_jax.bootstrap import known_groups, paired_difference
    from mvkp_jax.metrics import pose_errors_deg

    workdir = workdirs["method"]
    files = {p: p.stat().st_mtime_ns for p in workdir.rglob("*") if p.is_file()}
    rows = compare_workdir(str(workdir))
    assert {p: p.stat().st_mtime_ns for p in workdir.rglob("*") if p.is_file()} == files
    # The smoke config flips at test time, so evaluation saved the flipped predictions.
    saved = load_predictions(workdir)
    assert rows["test"]["n"] == len(saved["error_deg"])
    assert rows["test"]["flip"]["med_err"] == pytest.approx(np.median(saved["error_deg"]),
                                                            abs=1e-3)
    out = PoseEstimator.from_checkpoint(workdir, test_time_flip=False).predict(
        _test_images(workdir))
    plain = pose_errors_deg(np.stack([out["azimuth"], out["elevation"], out["tilt"]], -1),
                            saved["true"])
    assert rows["test"]["plain"]["acc_pi_6"] == pytest.approx(np.mean(plain < 30.0))
    d = rows["test"]["difference"]["acc_pi_6"]
    assert d["difference"] == pytest.approx(np.mean(saved["error_deg"] < 30.0)
                                            - np.mean(plain < 30.0))
    assert d["low"] <= d["difference"] <= d["high"]
    # Views of one chair are resampled together, as the reports' intervals are (the smoke
    # set's single test chair cannot be resampled: its images are).
    groups = known_groups(saved["instance"])
    assert rows["test"]["n_instances"] == (None if groups is None
                                           else np.unique(groups).size)
    grouped = paired_difference(saved["error_deg"], plain, groups=groups)
    assert (d["low"], d["high"]) == pytest.approx((grouped["acc_pi_6"]["low"],
                                                   grouped["acc_pi_6"]["high"]))


def test_symmetry_gap_pairs_the_baseline_with_the_method(workdirs, tmp_path):
    """The CLI on two runs of the same data: the second's paired differences are what their
    saved errors give, and nothing in the workdirs changes."""
    repo = Path(__file__).resolve().parents[1]
    method, baseline = workdirs["method"], workdirs["baseline"]
    files = {p: p.stat().st_mtime_ns for w in (method, baseline) for p in w.rglob("*")
             if p.is_file()}
    out = subprocess.run([sys.executable, "-m", "experiments.analyze", "symmetry",
                          f"--workdirs={method},{baseline}", f"--output={tmp_path / 'gap.md'}"],
                         cwd=repo, env={**os.environ, "PYTHONPATH": str(repo)},
                         capture_output=True, text=True, check=False, timeout=300)
    assert out.returncode == 0, out.stderr
    assert {p: p.stat().st_mtime_ns for w in (method, baseline) for p in w.rglob("*")
            if p.is_file()} == files
    result = json.loads((tmp_path / "gap.json").read_text())
    assert result["paired"]["reference"] == str(method)
    d = result["paired"]["differences"][str(baseline)]
    for split in ("test", "test_ood"):
        acc = [np.mean(load_predictions(w, split)["error_deg"] < 30.0)
               for w in (baseline, method)]
        assert d[split]["acc_pi_6"]["difference"] == pytest.approx(acc[0] - acc[1])
        assert d[split]["paired"] is True  # one data set: the same images and models
    assert "ratio_symmetry_aware" in d["test_ood"]
    assert f"Minus {method}" in (tmp_path / "gap.md").read_text()


def test_a_calibration_fitted_with_the_other_flip_setting_is_not_applied(workdirs):
    workdir = workdirs["baseline"]
    assert json.loads((workdir / CALIBRATION_FILE).read_text())["test_time_flip"] is True
    images = _test_images(workdir)[:2]
    with_flip = PoseEstimator.from_checkpoint(workdir).predict(images)
    assert with_flip["calibrated"].all()
    without = PoseEstimator.from_checkpoint(workdir, test_time_flip=False).predict(images)
    assert not without["calibrated"].any()
    np.testing.assert_array_equal(without["confidence"], without["raw_confidence"])


def test_training_recorded_its_environment_and_fingerprints_of_its_data(workdirs):
    from mvkp_jax import provenance
    from mvkp_jax.data.sources import synthetic_root
    from mvkp_jax.workdir import load_config, templates_path

    workdir = workdirs["method"]
    (run,) = provenance.read_runs(workdir)
    root = synthetic_root(load_config(workdir), workdir)
    assert run["data"] == provenance.synthetic_set_fingerprint(root)
    assert run["data"]["num_images"] == len(list((root / "images").iterdir()))
    assert run["templates"] == provenance.arrays_fingerprint(templates_path(workdir))
    assert run["environment"]["cpu"] == provenance.environment()["cpu"]
