"""Bad inputs fail early with errors that say what is wrong; bad numbers do not pass silently.

Covered elsewhere (not repeated here): correspondence softmax at temperatures 1e-4 .. 1e4 is
finite in ``test_correspondence.py::test_extreme_temperatures_finite``; a NaN loss stops the
loop naming the step in ``test_train.py::test_nan_loss_stops_with_the_step``.
"""

import collections
import errno
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import nnx

from experiments.configs import smoke
from mvkp_jax import losses, pipeline
from mvkp_jax.data.batch import validate_batch
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.keypoints import get_schema
from mvkp_jax.model_config import pose_model_config
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.loop import LoopConfig, NonFiniteLossError, run_loop
from mvkp_jax.train.optim import make_optimizer
from mvkp_jax.train.state import create_train_state, make_train_step
from mvkp_jax.train.writer import MetricWriter, read_metrics

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "scripts"))
import tiny_training

ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}

# ----------------------------------------------------------------------------- workdir


def _assert_fails_before_training(workdir: Path) -> None:
    with pytest.raises(OSError, match=f"workdir {re.escape(str(workdir))} is not writable"):
        pipeline.check_workdir(workdir)
    with pytest.raises(OSError, match="is not writable"):
        pipeline.train_and_evaluate(smoke.get_config(), workdir)


def test_workdir_that_cannot_be_created_fails_before_training(tmp_path):
    # Nobody, root included, can create a directory under a regular file.
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _assert_fails_before_training(blocker / "run")
    assert list(tmp_path.iterdir()) == [blocker] and blocker.read_text() == "x"


def test_read_only_workdir_fails_before_training(tmp_path, monkeypatch):
    # An existing workdir that refuses new files, as on a read-only mount. Root ignores mode
    # bits, so the refusal (EROFS) is simulated where the workdir is probed: any file created
    # in it through tempfile.
    workdir = tmp_path / "ro"
    workdir.mkdir()
    real = tempfile.NamedTemporaryFile

    def refuse_in_workdir(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve() == workdir.resolve():
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", refuse_in_workdir)
    _assert_fails_before_training(workdir)
    assert list(workdir.iterdir()) == []


def test_workdir_under_a_file_is_not_writable(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError, match="is not writable"):
        pipeline.check_workdir(tmp_path / "file" / "run")


def test_nearly_full_disk_fails_before_any_data(tmp_path, monkeypatch):
    usage = collections.namedtuple("usage", "total used free")
    free = 50 * 2**20
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(2**40, 2**40 - free, free))
    with pytest.raises(OSError, match="only 50 MiB free .* at least 200 MiB"):
        pipeline.check_workdir(tmp_path / "w")
    pipeline.check_workdir(tmp_path / "w", min_free_bytes=free)  # exactly enough passes
    with pytest.raises(OSError, match="MiB free"):
        pipeline.train_and_evaluate(smoke.get_config(), tmp_path / "run")
    assert list((tmp_path / "run").iterdir()) == []  # no config, data or checkpoints


# ----------------------------------------------------------------------------- CLI and names


def test_unknown_config_field_fails_before_data(tmp_path):
    workdir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.train", "--config=experiments/configs/smoke.py",
         "--config.model.bogus=1", f"--workdir={workdir}", "--noevaluate"],
        cwd=REPO, env=ENV, check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "bogus" in proc.stderr.strip().splitlines()[-1], proc.stderr[-1500:]
    assert not workdir.exists()


def test_unknown_component_names_list_every_valid_name():
    from mvkp_jax.losses.pose import POSE_LOSSES
    from mvkp_jax.train.optim import OPTIMIZERS
    for registry, make in [(losses.LOSSES, lambda: losses.get_loss("contrastve")),
                           (POSE_LOSSES, lambda: losses.get_pose_loss("contrastve")),
                           (OPTIMIZERS, lambda: make_optimizer("contrastve", 1e-3, steps=1))]:
        with pytest.raises(ValueError, match="unknown .*'contrastve'; valid") as err:
            make()
        assert registry and all(repr(name) in str(err.value) for name in registry), err.value


def test_more_views_than_azimuth_bins():
    config = smoke.get_config()
    config.model.num_views = 40
    config.model.pose.bins = (36, 18, 10)
    with pytest.raises(ValueError, match="num_views=40 exceeds the 36 azimuth bins"):
        CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(0))


# ----------------------------------------------------------------------------- images


@pytest.fixture(scope="module")
def estimator():
    """A random-init smoke-sized model with random template views (no training)."""
    config = smoke.get_config()
    m, s = int(config.model.num_views), int(config.data.image_size)
    n = get_schema(config.category).num_keypoints
    rng = np.random.default_rng(0)
    templates = {"image": rng.uniform(size=(m, s, s, 3)).astype(np.float32),
                 "keypoints": rng.uniform(4, s - 4, size=(m, n, 2)).astype(np.float32)}
    model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(0))
    return PoseEstimator(config, model, templates)


def test_prepare_converts_common_layouts(estimator):
    s = estimator.image_size
    gray = np.full((s, s), 128, np.uint8)
    rgba = np.dstack([np.full((s, s, 3), 51, np.uint8), np.zeros((s, s), np.uint8)])
    batch = estimator.prepare([gray, rgba, np.full((s, s, 1), 0.25, np.float32)])
    assert batch.shape == (3, s, s, 3) and batch.dtype == np.float32
    np.testing.assert_allclose(batch[0], 128 / 255, rtol=1e-6)
    np.testing.assert_allclose(batch[1], 0.2, rtol=1e-6)  # alpha dropped, not premultiplied
    np.testing.assert_allclose(batch[2], 0.25)
    result = estimator.predict(batch)
    assert all(np.isfinite(result[k]).all() for k in ("azimuth", "elevation", "tilt"))


def test_prepare_resizes_other_sizes_long_side_with_zero_padding(estimator):
    s = estimator.image_size
    tall = np.full((2 * s, s, 3), 0.8, np.float32)  # h = 2w: object fills half the width
    out = estimator.prepare(tall)[0]
    assert out.shape == (s, s, 3)
    np.testing.assert_allclose(out[:, s // 2 - s // 8: s // 2 + s // 8], 0.8, rtol=1e-5)
    assert np.abs(out[:, :2]).max() == 0 and np.abs(out[:, -2:]).max() == 0
    assert abs((out[..., 0] > 0.4).mean() - 0.5) <= 2 / s  # half the width, +-1 column each side


@pytest.mark.parametrize("images,match", [
    ([np.zeros((48, 48, 2), np.float32)], r"\(H, W, 3\).*got \(48, 48, 2\)"),
    ([np.zeros((48, 48, 3), np.int64)], "dtype must be uint8, uint16 or float; got int64"),
    ([np.zeros((2, 48, 48, 3), np.float32)], r"image 0 must be \(H, W, 3\)"),
    ([], "at least one image"),
    ([np.full((48, 48, 3), 200.0, np.float32)], r"float images must be in \[0, 1\]"),
])
def test_prepare_rejects_bad_images(estimator, images, match):
    with pytest.raises(ValueError, match=match):
        estimator.prepare(images)


def test_prepare_rejects_nan_and_inf(estimator):
    s = estimator.image_size
    image = np.full((s, s, 3), 0.5, np.float32)
    image[3, 4, 1] = np.nan
    image[5, 6, 0] = np.inf
    with pytest.raises(ValueError, match=r"images contains 2 NaN or infinite values"):
        estimator.prepare(image)


def test_predict_cli_with_an_empty_image_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.predict", f"--workdir={tmp_path / 'none'}",
         f"--images={tmp_path / 'empty' / '*.png'}", f"--output={tmp_path / 'p.jsonl'}"],
        cwd=REPO, env=ENV, check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "matches no file" in proc.stderr and "empty" in proc.stderr, proc.stderr[-1500:]
    assert not (tmp_path / "p.jsonl").exists()


def _valid_batch(b=2, n=5, d=7, size=8):
    rng = np.random.default_rng(0)
    return {"image": rng.uniform(size=(b, size, size, 3)).astype(np.float32),
            "angles": rng.uniform(-30, 30, size=(b, 3)).astype(np.float32),
            "keypoints": rng.uniform(0, size, size=(b, n, 2)).astype(np.float32),
            "keypoint_visible": np.ones((b, n), bool),
            "dense_keypoints": rng.uniform(0, size, size=(b, d, 2)).astype(np.float32),
            "dense_visible": np.ones((b, d), bool),
            "instance": np.arange(b, dtype=np.int32)}


@pytest.mark.parametrize("key,value", [("image", np.nan), ("image", -np.inf),
                                       ("angles", np.inf), ("angles", np.nan)])
def test_validate_batch_rejects_non_finite(key, value):
    batch = _valid_batch()
    validate_batch(batch)  # the untouched batch is valid
    batch[key] = batch[key].copy()
    batch[key].reshape(-1)[3] = value
    with pytest.raises(ValueError, match=f"'{key}' contains NaN or infinite values"):
        validate_batch(batch, source="shard_07")


# ----------------------------------------------------------------------------- numerics


def test_huge_learning_rate_stops_at_the_first_non_finite_step(tmp_path):
    steps, lr = 10, 1e3

    def fresh():
        tx = make_optimizer("sgd", lr, steps=steps)
        graphdef, state = create_train_state(tiny_training.TinyNet(nnx.Rngs(0)), tx,
                                             jax.random.key(0))
        return state, make_train_step(graphdef=graphdef, tx=tx, loss_fn=tiny_training.loss_fn)

    # Independent replay with the bare step: the first step whose loss is not finite.
    state, step = fresh()
    first_bad = None
    for s in range(steps):
        state, metrics = step(state, tiny_training.batch_fn(s))
        if not np.isfinite(float(metrics["loss"])):
            first_bad = s + 1
            break
    state, step = fresh()
    loop = LoopConfig(num_steps=steps, log_every=1, checkpoint_every=1, progress=False)
    kwargs = {"stage": "lr", "train_step": step, "batch_fn": tiny_training.batch_fn,
              "loop": loop, "checkpointer": Checkpointer(tmp_path, "lr"),
              "writer": MetricWriter(tmp_path), "meta": {}}
    if first_bad is None:  # the run survives: every logged loss must then be finite
        run_loop(state=state, **kwargs)
        assert all(np.isfinite(r["loss"]) for r in read_metrics(tmp_path, "lr"))
        return
    last = first_bad - 1 or None
    with pytest.raises(NonFiniteLossError, match=f"at step {first_bad} .*last checkpoint is "
                                                 f"step {last}"):
        run_loop(state=state, **kwargs)
    assert [r["step"] for r in read_metrics(tmp_path, "lr")] == list(range(1, first_bad))
    assert Checkpointer(tmp_path, "lr").latest_step() == last
