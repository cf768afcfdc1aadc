"""The workdir's layout and files (``mvkp_jax.workdir``)."""

import json

import ml_collections
import numpy as np
import pytest

from mvkp_jax import workdir as wd
from mvkp_jax.errors import CheckpointError, ConfigError


def test_paths_follow_the_layout(tmp_path):
    assert wd.config_path(tmp_path) == tmp_path / "config.json"
    assert wd.templates_path(tmp_path) == tmp_path / "templates.npz"
    assert wd.stage_dir(tmp_path, "pose") == tmp_path / "checkpoints" / "pose"
    assert wd.stage_dir(tmp_path, "pose", best=True) == tmp_path / "checkpoints" / "pose_best"
    assert wd.predictions_path(tmp_path, "val") == tmp_path / "report" / "val_predictions.npz"
    assert wd.synthetic_dir(tmp_path, "chair") == tmp_path / "data" / "chair"
    assert wd.renders_dir(tmp_path) == tmp_path / "data" / "renders"


def test_config_round_trip_and_refusals(tmp_path):
    config = ml_collections.ConfigDict({"seed": 3})
    wd.save_config(config, tmp_path)
    assert json.loads(wd.config_path(tmp_path).read_text()) == {"seed": 3}
    assert wd.read_stored_config(tmp_path) == {"seed": 3}
    assert wd.read_stored_config(tmp_path / "none") is None
    with pytest.raises(FileNotFoundError, match="not a workdir"):
        wd.load_config(tmp_path / "none")
    wd.config_path(tmp_path).write_text("[1]")
    with pytest.raises(ConfigError, match="holds a list"):
        wd.load_config(tmp_path)
    wd.config_path(tmp_path).write_text("{")
    with pytest.raises(ConfigError, match="not valid JSON"):
        wd.load_config(tmp_path)


def test_templates_and_predictions_round_trip(tmp_path):
    with pytest.raises(FileNotFoundError, match="templates.npz is missing"):
        wd.load_templates(tmp_path)
    views = {"image": np.zeros((2, 8, 8, 3)), "keypoints": np.zeros((2, 5, 2)),
             "angles": np.zeros((2, 3))}
    wd.save_templates(tmp_path, views)
    np.testing.assert_array_equal(wd.load_templates(tmp_path)["angles"], np.zeros((2, 3)))
    wd.templates_path(tmp_path).write_bytes(b"not an npz")
    with pytest.raises(CheckpointError, match="unreadable"):
        wd.load_templates(tmp_path)
    with pytest.raises(FileNotFoundError, match="experiments.evaluate"):
        wd.load_predictions(tmp_path)
    wd.save_predictions(tmp_path, "test", error_deg=np.arange(3.0))
    np.testing.assert_array_equal(wd.load_predictions(tmp_path)["error_deg"], np.arange(3.0))
    out = wd.write_report(tmp_path, {"n": 3}, "# hi\n")
    assert json.loads((out / "report.json").read_text()) == {"n": 3}
    assert (out / "report.md").read_text() == "# hi\n"
    assert not [p for p in tmp_path.rglob("*.tmp")]  # atomic writes leave no temporaries


def test_copy_stage_copies_one_stage(tmp_path):
    step = wd.stage_dir(tmp_path / "a", "descriptor") / "4"
    step.mkdir(parents=True)
    (step / "x").write_text("1")
    wd.stage_dir(tmp_path / "a", "pose").mkdir()
    wd.copy_stage(tmp_path / "a", tmp_path / "b", "descriptor")
    assert (wd.stage_dir(tmp_path / "b", "descriptor") / "4" / "x").read_text() == "1"
    assert not wd.stage_dir(tmp_path / "b", "pose").exists()
