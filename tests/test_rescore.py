"""experiments.evaluate --data_root: a trained model scored on another synthetic set's test
splits, and the ``data.views_per_instance`` option that such sets differ by."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mvkp_jax.analysis import rescore
from experiments.configs import smoke
from mvkp_jax import workdir as wd
from mvkp_jax.data import sources
from mvkp_jax.errors import ConfigError
from mvkp_jax.evaluation import evaluate_workdir, load_predictions
from mvkp_jax.inference import PoseEstimator

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, smoke_trained):
    """A trained smoke workdir (seed 0, 8 views per instance; conftest's, shared and
    read-only) and a seed-1 smoke set with one view per instance: {"trained": workdir,
    "other": data root}."""
    trained = smoke_trained.workdir
    config = smoke.get_config()
    config.seed, config.data.views_per_instance = 1, 1
    other = tmp_path_factory.mktemp("other")
    sources.prepare_data(config, other)
    return {"trained": trained, "other": sources.synthetic_root(config, other)}


def test_views_per_instance_reaches_the_data_set(runs):
    trained = json.loads((sources.synthetic_root(smoke.get_config(), runs["trained"])
                          / "meta.json").read_text())
    other = json.loads((runs["other"] / "meta.json").read_text())
    assert trained["views_per_instance"] == 8 and other["views_per_instance"] == 1
    assert other["num_instances"] == other["num_images"]  # one instance per image
    assert trained["num_instances"] == -(-trained["num_images"] // 8)


def test_a_stored_config_without_views_per_instance_reads_8():
    config = smoke.get_config()
    del config.data["views_per_instance"]
    from mvkp_jax.config_schema import legacy_value
    assert legacy_value(config, "data.views_per_instance") == 8



def test_test_views_per_instance_gives_each_scored_image_its_own_object(tmp_path):
    config = smoke.get_config()  # 24 train, 8 val, 8 in each of the 3 scored splits
    config.data.test_views_per_instance = 1
    sources.prepare_data(config, tmp_path)
    meta = json.loads((sources.synthetic_root(config, tmp_path) / "meta.json").read_text())
    assert (meta["views_per_instance"], meta["test_views_per_instance"]) == (8, 1)
    for split, objects in [("train", 3), ("val", 1), ("test", 8), ("test_ood", 8),
                           ("test_appearance", 8)]:
        examples = sources.load_split(config, tmp_path, split)
        assert len(np.unique(examples["instance"])) == objects, split
    from mvkp_jax.config_schema import legacy_value
    del config.data["test_views_per_instance"]
    assert legacy_value(config, "data.test_views_per_instance") == 0  # as views_per_instance
    config.data.test_views_per_instance = -1
    with pytest.raises(ConfigError, match="test_views_per_instance must be >= 1"):
        sources.prepare_data(config, tmp_path / "bad")

def test_rescore_scores_the_trained_model_on_the_other_sets_images(runs, tmp_path):
    trained = runs["trained"]
    before = {p: p.stat().st_mtime_ns for p in trained.rglob("*") if p.is_file()}
    config = rescore.other_set_config(trained, runs["other"])
    out = rescore.new_output(tmp_path / "rescored", trained, config)
    evaluate_workdir(trained, out=out, config=wd.load_config(out))
    assert not wd.checkpoints_dir(out).exists()  # the model was read where it is
    assert {p: p.stat().st_mtime_ns for p in trained.rglob("*") if p.is_file()} == before
    assert json.loads((out / rescore.PROVENANCE).read_text())["workdir"] == str(
        trained.resolve())
    config = wd.load_config(out)
    other_test = sources.load_split(config, out, "test")
    saved = load_predictions(out, "test")
    # The trained workdir's own model, predicting the other set's images by itself.
    expected = PoseEstimator.from_checkpoint(trained).predict(other_test["image"])
    pred = np.stack([expected["azimuth"], expected["elevation"], expected["tilt"]], -1)
    np.testing.assert_allclose(saved["predicted"], pred, atol=1e-3)
    np.testing.assert_allclose(saved["true"], other_test["angles"], atol=1e-4)
    own_test = load_predictions(trained, "test")["true"]
    assert saved["true"].shape != own_test.shape or not np.allclose(saved["true"], own_test)
    for split in ("test_ood", "test_appearance"):  # every shifted split of the other set
        assert len(load_predictions(out, split)["error_deg"]) == len(
            sources.load_split(config, out, split)["angles"])


def test_rescore_refuses_what_it_cannot_score_honestly(runs, tmp_path):
    trained = runs["trained"]
    own = sources.synthetic_root(smoke.get_config(), trained)
    with pytest.raises(FileExistsError, match="exists"):
        rescore.new_output(tmp_path, trained, rescore.other_set_config(trained, runs["other"]))
    with pytest.raises(ConfigError, match="not a complete synthetic set"):
        rescore.other_set_config(trained, tmp_path)
    same_seed = tmp_path / "same_seed"  # the training set's seed: instances may be shared
    shutil.copytree(own, same_seed)
    meta = json.loads((own / "meta.json").read_text())
    with pytest.raises(ConfigError, match="training set's seed"):
        rescore.other_set_config(trained, same_seed)
    (same_seed / "meta.json").write_text(json.dumps({**meta, "seed": 3, "image_size": 64}))
    with pytest.raises(ConfigError, match="64px"):
        rescore.other_set_config(trained, same_seed)
    assert not any(p.name.startswith((".a", ".b", ".c")) for p in tmp_path.iterdir())


def test_the_cli_refuses_an_existing_out_in_one_line(runs, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.evaluate", f"--workdir={runs['trained']}",
         f"--data_root={runs['other']}", f"--out={tmp_path}"],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True,
        text=True, timeout=300, check=False)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().endswith("evaluate writes a new folder")
    assert len(proc.stderr.strip().splitlines()) == 1
