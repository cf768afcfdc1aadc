"""A category made from one mesh goes through the library unchanged: make_data's command
line takes its name, training (smoke) runs on it and PoseEstimator predicts on it.

Over 30 s: the one smoke training of both stages with its evaluation (about 100 CPU-s with
the XLA cache warm, several minutes cold; on a 2-core machine shared with other jobs the wall
time is longer still) is what is being shown; everything else is seconds."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.configs import smoke
from mvkp_jax import pipeline
from mvkp_jax.data.sources import prepare_data
from mvkp_jax.data.synthetic_format import load_synthetic
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.keypoints import get_schema
from mvkp_jax.user_category import create, examples, registry

REPO = Path(__file__).resolve().parents[1]
NAME = "roundtrip_monitor"


@pytest.fixture(scope="module")
def category(tmp_path_factory):
    """The monitor example made into a registered category (restored afterwards)."""
    root = tmp_path_factory.mktemp("from_mesh")
    mesh_path = examples.export_examples(root / "meshes")[
        list(examples.EXAMPLE_FRAMES).index("monitor")]
    made = create.create_category(mesh_path, NAME, root / NAME, mode="category",
                                  num_keypoints=8, preview=False)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(registry.ENV_VAR, "")
        registry.register(made.definition.root)
        yield made.definition


def test_make_data_command_line_takes_the_new_name(category, tmp_path):
    out = tmp_path / "data"
    run = subprocess.run(
        [sys.executable, "-m", "experiments.make_data", f"--category={NAME}", "--num_images=6",
         "--image_size=48", "--views_per_instance=2", "--workers=1", f"--out={out}"],
        cwd=REPO, capture_output=True, text=True, timeout=300, check=False,
        env={**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"})
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout.strip().splitlines()[-1])["num_instances"] == 3
    data = load_synthetic(out, "all")
    n = category.schema.num_keypoints
    assert data.category == NAME and data.annotations["keypoints"].shape[1:] == (n, 2)
    assert data.annotations["dense_keypoints"].shape[1] == category.schema.num_dense
    assert data.annotations["keypoint_visible"].any()


def test_train_smoke_and_predict(category, tmp_path):
    config = smoke.get_config()
    config.category = NAME
    config.descriptor.steps = config.pose.steps = 2
    if not category.symmetry["flip_allowed"]:
        config.data.augment.flip_prob = 0.0
        config.pose.test_time_flip = False
    workdir = tmp_path / "wd"
    pipeline.train_and_evaluate(config, workdir)
    report = json.loads((workdir / "report" / "report.json").read_text())
    assert NAME in report["per_class"]
    images = prepare_data(config, workdir).split_arrays("test")["image"][:2]
    est = PoseEstimator.from_checkpoint(workdir)
    out = est.predict(np.round(images * 255).astype(np.uint8))
    for key in ("azimuth", "elevation", "tilt", "confidence"):
        assert out[key].shape == (2,) and np.all(np.isfinite(out[key]))
    assert get_schema(NAME).num_keypoints == len(category.keypoints)
