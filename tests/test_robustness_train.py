"""Hostile-user cases on the training side: stray files in checkpoints, a deleted config.json,
two make_data runs on one folder, bad enumerated values, hand-damaged workdir files, custom
components with the wrong signature, metrics rows repeated by a resume, full disks. Each
test reproduces one defect with real files in a tmp dir."""

import errno
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl import logging
from flax import nnx

from mvkp_jax import cli
from experiments.configs import smoke
from mvkp_jax import atomic, pipeline
from mvkp_jax import workdir as wd
from mvkp_jax.data import synthetic
from mvkp_jax.errors import CheckpointError, ConfigError, WorkdirInUseError
from mvkp_jax.experiment import restore_model
from mvkp_jax.model_config import pose_model_config
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train import checkpoint as checkpoint_module
from mvkp_jax.train import config_checks
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.experiment_state import abstract_train_state
from mvkp_jax.train.loop import LoopConfig, run_loop
from mvkp_jax.train.optim import make_optimizer
from mvkp_jax.train.state import create_train_state, make_train_step
from mvkp_jax.train.writer import MetricWriter, read_metrics

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "scripts"))
import tiny_training  # noqa: E402

ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
BAD = "tests.research.bad_components"
RESEARCH = "tests.research.my_losses"


def snapshot(root: Path) -> dict[str, str]:
    """SHA-256 of every file under ``root`` (relative path -> hex)."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _warnings(monkeypatch) -> list[str]:
    seen = []
    monkeypatch.setattr(logging, "warning", lambda msg, *a: seen.append(msg % a))
    return seen


def _marked(step: int) -> dict[str, np.ndarray]:
    return {"w": np.full((3,), float(step), np.float32), "b": np.arange(2) + step}


def _exit_line(capsys, fn) -> str:
    """Run ``fn`` and end its user error as the CLIs do (``cli.guard`` without --verbose):
    the exit status must be 2, with one line on stderr."""
    with pytest.raises(SystemExit) as exit_info:
        try:
            fn()
        except cli.USER_ERRORS as err:
            cli.fail(cli.one_line(err))
    assert exit_info.value.code == cli.EXIT_USER_ERROR
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


# ----------------------------------------------------------------------------- 3: checkpoints


def test_extra_files_in_a_step_folder_are_a_warning_not_corruption(tmp_path, monkeypatch):
    ckpt = Checkpointer(tmp_path, "pose")
    ckpt.save(4, _marked(4), {"step": 4})
    assert ckpt.save_best(2, _marked(2), {"step": 2}, 1.0)
    ckpt.close()
    (ckpt.best_directory / "2" / ".DS_Store").write_bytes(b"\0\0\0\1Bud1")
    (ckpt.best_directory / "2" / "state" / "my_notes.txt").write_text("looked fine")
    (ckpt.best_directory / ".DS_Store").write_bytes(b"finder")
    seen = _warnings(monkeypatch)
    state, meta = Checkpointer(tmp_path, "pose").restore(_marked(0), best=True)
    np.testing.assert_array_equal(state["w"], _marked(2)["w"])
    assert meta["step"] == 2
    assert len(seen) == 1 and "extra files" in seen[0]
    assert ".DS_Store" in seen[0] and "state/my_notes.txt" in seen[0]
    # A file the checksum lists that went missing is still corruption.
    listed = json.loads((ckpt.directory / "4" / checkpoint_module.CHECKSUM_FILE).read_text())
    (ckpt.directory / "4" / sorted(listed)[0]).unlink()
    with pytest.raises(CheckpointError, match=r"step 4 .* changed or missing"):
        Checkpointer(tmp_path, "pose").restore(_marked(0))


def _random_pose_state(config, seed: int, step: int):
    """A pose train state of ``config``'s shapes with random values (no training)."""
    model = nnx.eval_shape(lambda: CorrespondencePoseModel(pose_model_config(config),
                                                           rngs=nnx.Rngs(0)))
    abstract = abstract_train_state(config, model, "pose")
    rng = np.random.default_rng(seed)

    def fill(leaf):
        if np.issubdtype(leaf.dtype, np.floating):
            return rng.uniform(0.5, 1.5, leaf.shape).astype(leaf.dtype)
        return np.zeros(leaf.shape, leaf.dtype)

    state = jax.tree.map(fill, abstract)
    return state.replace(step=np.asarray(step, state.step.dtype))


def _first_param(model) -> np.ndarray:
    return np.asarray(jax.tree.leaves(nnx.split(model, nnx.Param, ...)[1])[0])


def test_a_deleted_best_step_falls_back_to_the_last_checkpoint(tmp_path, monkeypatch):
    config = smoke.get_config()
    wd.save_config(config, tmp_path)
    last, best = _random_pose_state(config, 1, 4), _random_pose_state(config, 2, 2)
    ckpt = Checkpointer(tmp_path, "pose")
    ckpt.save(4, last, {"step": 4})
    assert ckpt.save_best(2, best, {"step": 2}, 10.0)
    ckpt.close()
    want_last = np.asarray(jax.tree.leaves(last.params)[0])
    # As the old error advised: the best step deleted, its folder left empty.
    shutil.rmtree(ckpt.best_directory / "2")
    seen = _warnings(monkeypatch)
    _, model, info = restore_model(tmp_path)
    assert info == {"stage": "pose", "step": 4, "best": False}
    np.testing.assert_array_equal(_first_param(model), want_last)
    assert len(seen) == 1 and "best checkpoint is unusable" in seen[0]
    assert "no complete checkpoint" in seen[0]


def test_a_corrupt_best_falls_back_and_without_a_last_it_is_an_error(tmp_path, monkeypatch):
    ckpt = Checkpointer(tmp_path, "s")
    ckpt.save(4, _marked(4), {"step": 4})
    assert ckpt.save_best(2, _marked(2), {"step": 2}, 1.0)
    ckpt.close()
    listed = json.loads((ckpt.best_directory / "2" / checkpoint_module.CHECKSUM_FILE).read_text())
    victim = ckpt.best_directory / "2" / sorted(listed)[0]
    victim.write_bytes(victim.read_bytes() + b"flipped")
    seen = _warnings(monkeypatch)
    state, meta, used_best = Checkpointer(tmp_path, "s").restore_best_or_last(_marked(0))
    assert (used_best, meta["step"]) == (False, 4)
    np.testing.assert_array_equal(state["w"], _marked(4)["w"])
    assert len(seen) == 1 and "fails its checksum" in seen[0]
    shutil.rmtree(ckpt.directory)
    with pytest.raises(CheckpointError, match="fails its checksum"):
        Checkpointer(tmp_path, "s").restore_best_or_last(_marked(0))


# ----------------------------------------------------------------------------- 4: config.json


def _checkpointed_workdir(tmp_path: Path, config) -> Path:
    """A workdir whose config.json is gone but whose stage-1 checkpoint holds its config (as
    ``stages.run_stage`` writes it)."""
    workdir = tmp_path / "run"
    ckpt = Checkpointer(workdir, "descriptor")
    ckpt.save(2, _marked(2), {"config": config.to_dict(), "stage": "descriptor", "step": 2})
    ckpt.close()
    (workdir / "metrics.jsonl").write_text('{"step": 1, "stage": "descriptor", "loss": 1.0}\n')
    return workdir


def test_without_config_json_the_checkpoint_config_is_the_one_to_resume(tmp_path):
    workdir = _checkpointed_workdir(tmp_path, smoke.get_config())
    before = snapshot(workdir)
    other = smoke.get_config()
    other.pose.loss, other.descriptor.learning_rate, other.descriptor.steps = "authors", 0.01, 9
    with pytest.raises(ConfigError) as err:
        pipeline.train_and_evaluate(other, workdir)
    message = str(err.value)
    assert "another config" in message and "use a new workdir" in message
    assert "descriptor.learning_rate: 0.001 -> 0.01" in message
    assert "pose.loss: 'render_for_cnn' -> 'authors'" in message
    assert "config.json is missing" in message and "descriptor/2" in message
    assert snapshot(workdir) == before  # nothing written, config.json not recreated
    same = smoke.get_config()
    same.log_every = 3  # a resumable field
    config_checks.check_resume(same, workdir)  # may resume: pipeline writes config.json again


def test_a_stage_copied_by_copy_stage_is_not_read_as_the_workdirs_own_config(tmp_path):
    """A shared stage 1 (``workdir.copy_stage``) holds its source's config: a fresh workdir
    that trains stage 2 with other settings on it may start, and the record names the
    copy; without the record the same checkpoints would refuse it."""
    source = _checkpointed_workdir(tmp_path / "a", smoke.get_config())
    other = smoke.get_config()
    other.pose.loss = "authors"
    shared = tmp_path / "b"
    wd.copy_stage(source, shared, "descriptor")
    assert wd.shared_stages(shared) == {"descriptor": str(source.resolve())}
    config_checks.check_resume(other, shared)  # no error: a new workdir on a shared stage
    (shared / wd.SHARED_STAGES_FILE).unlink()
    with pytest.raises(ConfigError, match="another config"):
        config_checks.check_resume(other, shared)


def test_checkpoints_that_record_no_config_are_refused_without_config_json(tmp_path):
    workdir = tmp_path / "run"
    ckpt = Checkpointer(workdir, "pose")
    ckpt.save(2, _marked(2), {"step": 2})
    ckpt.close()
    with pytest.raises(ConfigError, match=r"config.json is missing and the checkpoints .*record "
                                          r"no config"):
        config_checks.check_resume(smoke.get_config(), workdir)


# ----------------------------------------------------------------------------- 5: make_data

_HOLD = ("import sys, time; from mvkp_jax.workdir_lock import WorkdirLock; "
         "lock = WorkdirLock(sys.argv[1]).acquire(); print('locked', flush=True); "
         "time.sleep(120)")


def test_make_data_refuses_a_folder_another_process_is_writing(tmp_path):
    out = tmp_path / "set"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], env=ENV,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = snapshot(out)
        proc = subprocess.run(
            [sys.executable, "-m", "experiments.make_data", "--category=chair",
             "--num_images=2", "--image_size=32", f"--out={out}"], cwd=REPO, env=ENV,
            capture_output=True, text=True, timeout=300, check=False)
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and f"in use by PID {holder.pid}" in lines[0], proc.stderr
        with pytest.raises(WorkdirInUseError, match=f"PID {holder.pid}"):
            synthetic.generate("chair", 2, 32, out, progress=False)
        assert snapshot(out) == before and sorted(before) == ["lock.json"]
    finally:
        holder.kill()
        holder.wait()


def test_two_writers_of_one_file_do_not_collide(tmp_path, monkeypatch):
    # Another writer finishes the same file while this one is mid-write (as a second
    # make_data used to): with one fixed temporary name, the first rename found no file.
    path = tmp_path / "chunks" / "000000.npz"
    path.parent.mkdir()
    real_savez, calls = np.savez, []

    def savez_interrupted(f, **arrays):
        calls.append(1)
        if len(calls) == 1:
            synthetic._save_npz_atomic(path, {"x": np.arange(2)})  # the other writer
        real_savez(f, **arrays)

    monkeypatch.setattr(np, "savez", savez_interrupted)
    synthetic._save_npz_atomic(path, {"x": np.arange(5)})
    with np.load(path) as f:
        np.testing.assert_array_equal(f["x"], np.arange(5))  # the last rename wins, whole
    assert [p.name for p in path.parent.iterdir()] == ["000000.npz"]


def test_an_image_cv2_cannot_write_is_an_error_naming_it(tmp_path):
    # cv2.imwrite returns False (it does not raise) when it cannot write: here the images
    # folder is missing, as on a disk where it could not be created.
    with pytest.raises(OSError, match=r"could not write .*images/000007\.png"):
        synthetic._write_images(tmp_path, 7, np.zeros((2, 8, 8, 3), np.uint8))


def test_disk_full_errors_name_the_file(tmp_path, monkeypatch):
    def full(tmp):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    target = tmp_path / "report.md"
    with pytest.raises(OSError, match=r"No space left on device.*report\.md") as err:
        atomic.write_atomic(target, full)
    assert err.value.errno == errno.ENOSPC and not list(tmp_path.iterdir())

    writer = MetricWriter(tmp_path)

    class FullFile:
        def write(self, text):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def flush(self):
            pass

        def close(self):
            pass

    writer._jsonl.close()
    writer._jsonl = FullFile()
    with pytest.raises(OSError, match=r"No space left.*metrics\.jsonl"):
        writer.write_scalars(1, {"loss": 1.0}, stage="s")

    ckpt = Checkpointer(tmp_path, "s")
    manager = ckpt._last_manager()
    monkeypatch.setattr(manager, "save", lambda *a, **k: (_ for _ in ()).throw(
        OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))))
    with pytest.raises(OSError, match=r"saving checkpoint step 3 failed .*checkpoints/s/3"):
        ckpt.save(3, _marked(3), {"step": 3})


# ----------------------------------------------------------------------------- 6: enums


@pytest.mark.parametrize("field,value,match", [
    ("pose.decode", "sfot", r"pose.decode must be one of \('argmax', 'soft'\); got 'sfot'"),
    ("descriptor.supervision", "dnese", r"descriptor.supervision must be one of \('skeleton'"),
    ("pose.feature_cache_dtype", "float8", r"pose.feature_cache_dtype must be one of "
                                           r"\('float16', 'bfloat16', 'float32'\)"),
    ("model.correspondence.variant", "soft", r"variant must be one of \('softmax', 'authors'"),
    ("data.source", "pascal", r"data.source must be one of \('synthetic', 'folder', 'keypoint5'"),
    ("category", "chiar", r"category: unknown category 'chiar'; valid: chair, sofa, bed, table"),
    ("data.regime", "X", r"data.regime must be one of \('N', 'D'\)"),
    ("method", "basline", r"method must be one of \('method', 'baseline'\)"),
    ("descriptor.optimizer", "adamm", r"unknown descriptor.optimizer 'adamm'; valid names: "
                                      r"\['adam', 'adamw', 'lamb', 'sgd'\]"),
    ("pose.schedule", "cosin", r"unknown pose.schedule 'cosin'; valid names: \['constant'"),
    ("descriptor.loss", "infonse", r"descriptor.loss: unknown loss 'infonse'; valid names"),
    ("pose.loss", "authrs", r"pose.loss: unknown pose loss 'authrs'; valid names"),
])
def test_bad_enumerated_values_fail_before_any_work(tmp_path, field, value, match):
    config = smoke.get_config()
    section, _, leaf = field.rpartition(".")
    node = config
    for key in section.split(".") if section else ():
        node = node[key]
    node[leaf] = value
    workdir = tmp_path / "run"
    with pytest.raises(ConfigError, match=match):
        pipeline.train_and_evaluate(config, workdir)
    assert not workdir.exists()


def test_a_bad_decode_is_one_line_and_the_corrected_rerun_is_not_locked_out(tmp_path, capsys):
    config = smoke.get_config()
    config.pose.decode = "sfot"
    workdir = tmp_path / "run"
    line = _exit_line(capsys, lambda: pipeline.train_and_evaluate(config, workdir))
    assert "pose.decode must be one of ('argmax', 'soft'); got 'sfot'" in line
    assert not workdir.exists()  # so the corrected run starts afresh
    config_checks.validate_config(smoke.get_config())


# ----------------------------------------------------------------------------- 10: workdir files


def test_config_json_missing_a_field_names_the_file_and_field(tmp_path, capsys):
    wd.save_config(smoke.get_config(), tmp_path)
    stored = json.loads(wd.config_path(tmp_path).read_text())
    del stored["model"]["num_views"]
    wd.config_path(tmp_path).write_text(json.dumps(stored))
    line = _exit_line(capsys, lambda: restore_model(tmp_path))
    assert f"{wd.config_path(tmp_path)} lacks config field(s) model.num_views" in line
    # A field the code reads with a default (added after old workdirs) may be absent.
    stored["model"]["num_views"] = 3
    del stored["pose"]["test_time_flip"], stored["data"]["num_test_ood"]
    wd.config_path(tmp_path).write_text(json.dumps(stored))
    assert wd.load_config(tmp_path).model.num_views == 3


def test_templates_missing_an_array_name_the_file_and_array(tmp_path, capsys):
    m = 3
    views = {"image": np.zeros((m, 16, 16, 3), np.float32),
             "keypoints": np.zeros((m, 10, 2), np.float32), "angles": np.zeros((m, 3))}
    atomic.save_npz(wd.templates_path(tmp_path), {k: v for k, v in views.items()
                                                  if k != "keypoints"})
    line = _exit_line(capsys, lambda: wd.load_templates(tmp_path))
    assert f"{wd.templates_path(tmp_path)} lacks ['keypoints']" in line
    atomic.save_npz(wd.templates_path(tmp_path), {**views, "angles": np.zeros((2, 3))})
    with pytest.raises(CheckpointError, match=r"angles has shape \(2, 3\)"):
        wd.load_templates(tmp_path)
    atomic.save_npz(wd.templates_path(tmp_path), views)
    assert sorted(wd.load_templates(tmp_path)) == ["angles", "image", "keypoints"]


# ----------------------------------------------------------------------------- 11: components


@pytest.mark.parametrize("field,name,match", [
    ("descriptor.loss", f"{BAD}:two_argument_loss",
     r"descriptor.loss '.*two_argument_loss': expected signature \(desc1, desc2, points1, "
     r"points2, valid, key, \*, stride\) -> \(loss, aux\), got \(desc1, desc2\)"),
    ("descriptor.loss", f"{BAD}:loss_without_aux",
     r"loss_without_aux' returned ArrayImpl; expected \(desc1"),
    ("pose.loss", f"{BAD}:pose_loss_without_bins",
     r"pose.loss '.*pose_loss_without_bins': expected signature \(logits, angles, bins\) -> "
     r"\(loss, aux\), got \(logits, angles\)"),
    ("pose.schedule", f"{RESEARCH}:nearest_far_hinge",
     r"pose.schedule '.*nearest_far_hinge': expected signature \(learning_rate, steps"),
])
def test_a_component_with_the_wrong_signature_fails_before_any_data(tmp_path, capsys, field,
                                                                     name, match):
    config = smoke.get_config()
    section, leaf = field.split(".")
    config[section][leaf] = name
    workdir = tmp_path / "run"
    line = _exit_line(capsys, lambda: pipeline.train_and_evaluate(config, workdir))
    assert re.search(match, line), line
    assert not workdir.exists()


def test_a_right_custom_loss_and_optax_sgd_pass_the_checks():
    config = smoke.get_config()
    config.descriptor.loss = f"{RESEARCH}:nearest_far_hinge"
    config.descriptor.optimizer = "optax:sgd"
    config.descriptor.weight_decay = 1e-4
    config.pose.loss = f"{RESEARCH}:halved_cross_entropy"
    config_checks.validate_config(config)


def test_an_optimizer_without_weight_decay_gets_it_chained():
    # optax.sgd takes no weight_decay: it is added to the gradient before the update, so
    # on p -> sum(p^2) the update is -lr * (2 p + wd p) = -0.1 * 2.5 p (hand-derived).
    tx = make_optimizer("optax:sgd", 0.1, steps=10, weight_decay=0.5)
    params = jnp.array([1.0, 2.0])
    updates, _ = tx.update(2 * params, tx.init(params), params)
    np.testing.assert_allclose(updates, [-0.25, -0.5], rtol=1e-6)
    plain = make_optimizer("optax:sgd", 0.1, steps=10, weight_decay=0.0)
    updates, _ = plain.update(2 * params, plain.init(params), params)
    np.testing.assert_allclose(updates, [-0.2, -0.4], rtol=1e-6)
    with pytest.raises(ConfigError, match=r"optimizer 'optax:sgd' takes no \['beta'\]"):
        make_optimizer("optax:sgd", 0.1, steps=10, beta=0.9)


def test_an_import_path_schedule_gets_only_the_keywords_it_takes():
    # halving_schedule takes `every` only; the config always holds cosine's warmup and
    # step's factor at their no-op values, which are dropped (another value is refused).
    kwargs = {"warmup": 0, "every": 2, "factor": 0.1}
    tx = make_optimizer("sgd", 0.4, steps=10, schedule=f"{RESEARCH}:halving_schedule",
                        schedule_kwargs=kwargs, momentum=0.0)
    params = jnp.array([1.0])
    state = tx.init(params)
    lrs = []
    for _ in range(4):
        updates, state = tx.update(jnp.array([1.0]), state, params)
        lrs.append(-float(updates[0]))
    np.testing.assert_allclose(lrs, [0.4, 0.4, 0.2, 0.2], rtol=1e-6)
    with pytest.raises(ConfigError, match=r"schedule '.*halving_schedule' takes no \['warmup'\]"):
        make_optimizer("sgd", 0.4, steps=10, schedule=f"{RESEARCH}:halving_schedule",
                       schedule_kwargs={**kwargs, "warmup": 5})


def test_loss_kwargs_flags_for_an_import_path_loss_point_to_a_config_file(capsys):
    argv = ["train", "--config.descriptor.loss_kwargs.my_loss.alpha=2"]
    with pytest.raises(SystemExit) as exit_info:
        cli._unknown_config_field(argv, KeyError("my_loss"))
    assert exit_info.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "add it in a config file" in lines[0]
    assert "c.descriptor.loss_kwargs.<callable>" in lines[0]


# ----------------------------------------------------------------------------- 12: metrics


def _tiny_loop(workdir: Path, *, log_every: int, fail_at: int | None = None):
    model = tiny_training.TinyNet(nnx.Rngs(0))
    tx = make_optimizer("adam", 1e-2, steps=8)
    graphdef, state = create_train_state(model, tx, jax.random.key(42))

    def batch_fn(step):
        if step == fail_at:  # killed before this batch: no checkpoint on the way out
            raise RuntimeError("killed")
        return tiny_training.batch_fn(step)

    writer = MetricWriter(workdir)
    try:
        run_loop(stage="tiny", state=state,
                 train_step=make_train_step(graphdef=graphdef, tx=tx,
                                            loss_fn=tiny_training.loss_fn),
                 batch_fn=batch_fn,
                 loop=LoopConfig(num_steps=8, log_every=log_every, checkpoint_every=4,
                                 progress=False),
                 checkpointer=Checkpointer(workdir, "tiny"), writer=writer, meta={})
    finally:
        writer.close()


def test_rows_a_killed_run_logged_after_its_checkpoint_are_superseded(tmp_path):
    reference = tmp_path / "reference"
    _tiny_loop(reference, log_every=1)
    losses = {r["step"]: r["loss"] for r in read_metrics(reference, "tiny")}
    assert sorted(losses) == list(range(1, 9))
    run = tmp_path / "run"
    with pytest.raises(RuntimeError, match="killed"):
        _tiny_loop(run, log_every=1, fail_at=6)  # rows 1..6 logged, checkpoint at step 4
    assert Checkpointer(run, "tiny").latest_step() == 4
    _tiny_loop(run, log_every=3)  # resumes at 4, logs steps 6 and 8 (a resumable change)
    rows = read_metrics(run, "tiny")
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 6, 8]  # the old 5 and 6 dropped
    # Deterministic resume: each row is the mean of the reference's per-step losses.
    np.testing.assert_allclose([r["loss"] for r in rows[:4]], [losses[s] for s in (1, 2, 3, 4)],
                               rtol=1e-5)
    np.testing.assert_allclose(rows[4]["loss"], (losses[5] + losses[6]) / 2, rtol=1e-5)
    np.testing.assert_allclose(rows[5]["loss"], (losses[7] + losses[8]) / 2, rtol=1e-5)
    raw = [json.loads(line) for line in wd.metrics_path(run).read_text().splitlines()]
    assert sum(r["step"] == 6 for r in raw if "loss" in r) == 2  # the file is only appended to


def test_files_without_resume_rows_keep_the_last_row_of_each_step(tmp_path):
    rows = [{"step": 1, "stage": "a", "loss": 3.0}, {"step": 2, "stage": "a", "loss": 2.0},
            {"step": 2, "stage": "a", "val_med_err": 40.0},
            {"step": 2, "stage": "a", "loss": 2.5}, {"step": 1, "stage": "b", "loss": 9.0}]
    wd.metrics_path(tmp_path).write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert read_metrics(tmp_path) == [rows[0], rows[2], rows[3], rows[4]]
    assert read_metrics(tmp_path, "b") == [rows[4]]
