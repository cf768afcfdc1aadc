"""experiments.evaluate --out (predictions of chosen splits into a new folder, the model
read where it is) and the experiments.analyze sub-commands that read such folders."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mvkp_jax import workdir as wd
from mvkp_jax.analysis import fit_gap, flip
from mvkp_jax.data import sources

REPO = Path(__file__).resolve().parents[1]


def _run(*args):
    proc = subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_flip_both_then_paired_is_flip_gain(smoke_trained, tmp_path):
    workdir, out = smoke_trained.workdir, tmp_path / "flip"
    _run("experiments.evaluate", f"--workdir={workdir}", "--splits=test,test_ood",
         "--test_time_flip=both", f"--out={out}")
    assert not wd.checkpoints_dir(out / "flip_on").exists()
    assert json.loads((out / "flip_on" / "evaluated_from.json").read_text())[
        "workdir"] == str(workdir.resolve())
    table = tmp_path / "paired.md"
    _run("experiments.analyze", "paired", f"--reference={out / 'flip_off'}",
         f"--variant={out / 'flip_on'}", "--names=plain,flip", f"--output={table}")
    rows = json.loads(table.with_suffix(".json").read_text())["splits"]
    expected = flip.compare_workdir(str(workdir))  # predicts both settings itself
    for split in ("test", "test_ood"):
        for name in ("plain", "flip"):
            assert rows[split][name]["acc_pi_6"] == pytest.approx(
                expected[split][name]["acc_pi_6"])
            assert rows[split][name]["med_err"] == pytest.approx(
                expected[split][name]["med_err"], abs=1e-3)
        assert rows[split]["difference"]["acc_pi_6"]["difference"] == pytest.approx(
            expected[split]["difference"]["acc_pi_6"]["difference"])
    assert "Acc_pi/6 flip minus plain" in table.read_text()


def test_splits_then_fit_is_fit_gap(smoke_trained, tmp_path):
    workdir, out = smoke_trained.workdir, tmp_path / "fit"
    _run("experiments.evaluate", f"--workdir={workdir}", "--splits=train,test",
         "--num_images=5", "--seed=2", f"--out={out}")
    saved = wd.load_predictions(out, "train")
    num_train = len(sources.load_split(smoke_trained.config, workdir, "train")["image"])
    np.testing.assert_array_equal(saved["index"], fit_gap.sample_indices(num_train, 5, seed=2))
    table = tmp_path / "fit.md"
    _run("experiments.analyze", "fit", f"--workdirs={out}", "--splits=train,test",
         f"--output={table}")
    got = json.loads(table.with_suffix(".json").read_text())["results"][str(out)]
    expected = fit_gap.fit_gap(workdir, ["train", "test"], sample_size=5, seed=2)
    for split in ("train", "test"):
        assert got[split]["n"] == expected[split]["n"]
        assert got[split]["metrics"]["acc_pi_6"] == pytest.approx(
            expected[split]["metrics"]["acc_pi_6"])
    assert got["train"]["minus_last"]["acc_pi_6"]["difference"] == pytest.approx(
        expected["train"]["minus_last"]["acc_pi_6"]["difference"])
