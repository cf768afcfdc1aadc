"""Nothing lost, nothing mixed: tools never touch files they did not write, a rerun must fit
the workdir's config, one run per workdir, configs checked before any work, checkpoints
verified, resume idempotent. Each test reproduces a bug of the code before these checks,
with real files in a tmp dir. The CLI table is in ``test_cli_fuzz.py``."""

import hashlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import ml_collections
import pytest
from absl import logging
from flax import nnx

from experiments.configs import smoke
from mvkp_jax import pipeline
from mvkp_jax.config_schema import legacy_value
from mvkp_jax.data import sources, synthetic
from mvkp_jax.errors import ConfigError, DirectoryNotOwnedError, WorkdirInUseError
from mvkp_jax.train import config_checks
from mvkp_jax.train.checkpoint import Checkpointer, CheckpointError
from mvkp_jax.train.loop import LoopConfig, run_loop
from mvkp_jax.train.optim import make_optimizer
from mvkp_jax.train.state import create_train_state, make_train_step
from mvkp_jax.train.writer import MetricWriter, read_metrics
from mvkp_jax.workdir import load_config, save_config
from mvkp_jax.workdir_lock import LOCK_NAME, WorkdirLock

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "scripts"))
import tiny_training  # noqa: E402

ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
SIZE = 32
SCENE = synthetic.SceneConfig(views_per_instance=3)


def snapshot(root: Path) -> dict[str, str]:
    """SHA-256 of every file under ``root`` (relative path -> hex)."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def assert_unchanged(before: dict[str, str], root: Path) -> None:
    after = snapshot(root)
    changed = sorted(k for k in before if after.get(k) != before[k])
    assert not changed, f"pre-existing files changed or deleted: {changed}"


def _generate(path, **kw):
    args = dict(category="chair", num_images=3, image_size=SIZE, out_dir=path, seed=3,
                config=SCENE, progress=False)
    args.update(kw)
    return synthetic.generate(**args)


def _user_folder(root: Path) -> Path:
    """A user's folder in make_data's layout but without its meta.json."""
    (root / "images").mkdir(parents=True)
    (root / "chunks").mkdir()
    (root / "images" / "000000.png").write_bytes(b"my own picture, not a render")
    (root / "images" / "holiday.jpg").write_bytes(os.urandom(64))
    (root / "chunks" / "notes.txt").write_text("mine")
    (root / "holiday.jpg").write_bytes(os.urandom(64))
    return root


# ----------------------------------------------------------------------------- make_data


@pytest.mark.parametrize("overwrite", [False, True])
def test_make_data_refuses_a_folder_it_did_not_make(tmp_path, overwrite):
    root = _user_folder(tmp_path / "photos")
    before = snapshot(root)
    with pytest.raises(DirectoryNotOwnedError, match="not made by this tool"):
        _generate(root, overwrite=overwrite)
    assert_unchanged(before, root)
    assert set(snapshot(root)) == set(before)  # nothing added either


def test_make_data_refuses_a_foreign_meta_json(tmp_path):
    root = tmp_path / "other_tool"
    root.mkdir()
    (root / "meta.json").write_text(json.dumps({"camera": "x100"}))
    (root / "images").mkdir()
    (root / "images" / "000001.png").write_bytes(b"theirs")
    before = snapshot(root)
    with pytest.raises(DirectoryNotOwnedError, match="meta.json was not written by this tool"):
        _generate(root, overwrite=True)
    assert_unchanged(before, root)


def test_overwrite_removes_only_what_the_tool_wrote(tmp_path):
    root = _generate(tmp_path / "set")
    (root / "images" / "holiday.jpg").write_bytes(b"a user's photo")
    (root / "README.txt").write_text("my notes about this set")
    (root / "chunks").mkdir()
    (root / "chunks" / "keep.txt").write_text("mine")
    foreign = {k: v for k, v in snapshot(root).items()
               if k in ("images/holiday.jpg", "README.txt", "chunks/keep.txt")}
    with pytest.raises(ConfigError, match="num_images"):
        _generate(root, num_images=4)
    _generate(root, num_images=4, overwrite=True)
    assert_unchanged(foreign, root)
    data = synthetic.load_synthetic(root, "all")
    assert len(data) == 4
    assert sorted(p.name for p in (root / "images").glob("*.png")) == [
        f"{i:06d}.png" for i in range(4)]


def test_an_empty_or_new_folder_is_written(tmp_path):
    (tmp_path / "empty").mkdir()
    for root in (tmp_path / "empty", tmp_path / "new" / "deeper"):
        assert len(synthetic.load_synthetic(_generate(root), "all")) == 3


# ----------------------------------------------------------------------------- rerun config


def _stored_workdir(tmp_path: Path, config=None) -> Path:
    """A workdir as experiments.train leaves it, as far as the resume check reads it."""
    workdir = tmp_path / "run"
    save_config(config or smoke.get_config(), workdir)
    (workdir / "metrics.jsonl").write_text('{"step": 1, "stage": "descriptor", "loss": 1.0}\n')
    return workdir


@pytest.mark.parametrize("field,value", [("descriptor.loss", "infonce"),
                                         ("data.num_train", 30), ("data.image_size", 64),
                                         ("pose.steps", 2), ("seed", 5)])
def test_rerun_with_another_config_stops_before_writing(tmp_path, field, value):
    workdir = _stored_workdir(tmp_path)
    before = snapshot(workdir)
    config = smoke.get_config()
    section, _, leaf = field.rpartition(".")
    (config[section] if section else config)[leaf] = value
    with pytest.raises(ConfigError, match=rf"another config \({field}: .*use a new workdir"):
        pipeline.train_and_evaluate(config, workdir)
    assert_unchanged(before, workdir)
    assert set(snapshot(workdir)) == set(before)


def test_fields_documented_as_safe_may_change(tmp_path):
    workdir = _stored_workdir(tmp_path)
    config = smoke.get_config()
    config.pose.steps = 40
    config.descriptor.steps = 40
    config.progress = True
    config.log_every = 7
    config.checkpoint.every = 3
    config.checkpoint.keep = 5
    config.pose.eval_every = 9
    config_checks.check_resume(config, workdir)  # no error
    # Stage 1 may not grow once stage 2 started from its old encoder.
    (workdir / "checkpoints" / "pose").mkdir(parents=True)
    with pytest.raises(ConfigError, match="descriptor.steps: 4 -> 40 .stage 2 has started"):
        config_checks.check_resume(config, workdir)


def test_a_workdir_older_than_a_field_resumes_only_at_its_legacy_value(tmp_path):
    old = smoke.get_config()
    del old.pose["test_time_flip"]  # as a workdir written before the option existed
    del old.data.augment["flip_prob"]
    workdir = _stored_workdir(tmp_path, old)
    config = smoke.get_config()
    config.pose.test_time_flip, config.data.augment.flip_prob = False, 0.0
    config_checks.check_resume(config, workdir)  # what the code read in their absence
    for path, value in config_checks.LEGACY_DEFAULTS.items():
        assert path in config_checks.flatten(config_checks.as_json(config), whole=())
        assert legacy_value(old, path) == value  # what the code reads from the old config
    config.pose.test_time_flip = True
    with pytest.raises(ConfigError, match=r"pose.test_time_flip: '<absent>' -> True"):
        config_checks.check_resume(config, workdir)
    config.pose.test_time_flip, config.data.augment.flip_prob = False, 0.5
    with pytest.raises(ConfigError, match=r"data.augment.flip_prob: '<absent>' -> 0.5"):
        config_checks.check_resume(config, workdir)


def test_a_workdir_older_than_the_schedule_kwargs_resumes_at_their_no_op_values(tmp_path):
    old = smoke.get_config()
    old.descriptor.schedule_kwargs = ml_collections.ConfigDict()  # as stored before 2026-12-22
    old.pose.schedule_kwargs = ml_collections.ConfigDict()
    workdir = _stored_workdir(tmp_path, old)
    config = smoke.get_config()
    assert config.pose.schedule_kwargs.warmup == 0
    config_checks.check_resume(config, workdir)  # {} and the no-op values train alike
    config.pose.schedule_kwargs.warmup = 500
    with pytest.raises(ConfigError, match=r"pose.schedule_kwargs.warmup: '<absent>' -> 500"):
        config_checks.check_resume(config, workdir)
    config.pose.schedule_kwargs.warmup = 0
    config.descriptor.schedule_kwargs.surprise = 1  # an open section's key: still compared
    with pytest.raises(ConfigError, match=r"descriptor.schedule_kwargs.surprise"):
        config_checks.check_resume(config, workdir)


def test_training_on_every_style_refuses_an_out_of_family_split(tmp_path):
    config = smoke.get_config()
    config.data.hold_out_styles = False
    assert config.data.num_test_ood > 0
    with pytest.raises(ConfigError, match="set data.num_test_ood=0"):
        sources.prepare_data(config, tmp_path)
    assert not (tmp_path / "data").exists()


def test_workdir_data_set_made_with_other_arguments_is_refused(tmp_path):
    config = smoke.get_config()
    config.data.num_train, config.data.num_val, config.data.num_test = 3, 1, 1
    config.data.image_size = 16
    config.data.num_template_renders = 2
    sources.prepare_data(config, tmp_path)
    data_dir = tmp_path / "data" / "chair"
    before = snapshot(data_dir)
    config.data.num_train = 4
    with pytest.raises(ConfigError, match=r"made with other arguments \(differ: \['num_images'"):
        sources.prepare_data(config, tmp_path)
    assert_unchanged(before, data_dir)


def test_render_caches_record_what_they_were_made_from(tmp_path):
    config = smoke.get_config()
    config.data.num_train, config.data.num_val, config.data.num_test = 3, 1, 1
    config.data.image_size = 16
    config.data.num_template_renders = 2
    first = sources.prepare_data(config, tmp_path)
    pool_path = next((tmp_path / "data" / "renders").glob("template_pool_*.npz"))
    # A cache file without a record of its making (stale, or from an older version) is
    # rendered afresh rather than trusted.
    np.savez(pool_path, **{k: np.zeros_like(v) for k, v in first.template_pool.items()})
    again = sources.prepare_data(config, tmp_path).template_pool
    np.testing.assert_array_equal(again["image"], first.template_pool["image"])
    # The template views a trained model depends on are refused, not replaced.
    other = tmp_path / "other"
    bigger = config.copy_and_resolve_references()
    bigger.data.image_size = 32
    (other / "data").mkdir(parents=True)
    (other / "templates.npz").write_bytes((tmp_path / "templates.npz").read_bytes())
    before = snapshot(other)
    with pytest.raises(ConfigError, match=r"templates.npz was made from other settings "
                                          r"\(differ: \['image_size'\]\)"):
        sources.prepare_data(bigger, other)
    assert_unchanged(before, other)


# ----------------------------------------------------------------------------- lock


_HOLD = ("import sys, time; from mvkp_jax.workdir_lock import WorkdirLock; "
         "lock = WorkdirLock(sys.argv[1]).acquire(); print('locked', flush=True); "
         "time.sleep(120)")


def test_second_run_on_a_locked_workdir_stops_with_one_line(tmp_path):
    workdir = tmp_path / "run"
    workdir.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(workdir)], env=ENV,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = snapshot(workdir)
        proc = subprocess.run(
            [sys.executable, "-m", "experiments.train", "--config=experiments/configs/smoke.py",
             f"--workdir={workdir}"], cwd=REPO, env=ENV, capture_output=True, text=True,
            timeout=120, check=False)
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1, proc.stderr[-2000:]
        assert f"in use by PID {holder.pid} on host {socket.gethostname()}" in lines[0]
        assert_unchanged(before, workdir)
        assert not (workdir / "config.json").exists()
        with pytest.raises(WorkdirInUseError, match=f"PID {holder.pid}"):
            pipeline.train_and_evaluate(smoke.get_config(), workdir)
    finally:
        holder.kill()
        holder.wait()


def test_stale_lock_is_taken_over_with_a_warning(tmp_path, monkeypatch):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "host": "h", "since": 1}))
    warnings = []
    monkeypatch.setattr(logging, "warning", lambda msg, *a: warnings.append(msg % a))
    with WorkdirLock(tmp_path) as lock:
        held = json.loads(lock.path.read_text())
        assert held["pid"] == os.getpid() and held["host"] == socket.gethostname()
        with pytest.raises(WorkdirInUseError):  # even from this process: one run only
            WorkdirLock(tmp_path).acquire()
    assert len(warnings) == 1 and f"stale lock of PID {dead.pid} on host h" in warnings[0]
    assert not (tmp_path / LOCK_NAME).exists()


# ----------------------------------------------------------------------------- config checks


@pytest.mark.parametrize("field,value,match", [
    ("descriptor.steps", 0, r"descriptor.steps must be >= 1; got 0"),
    ("pose.steps", -2, r"pose.steps must be >= 1; got -2"),
    ("pose.batch_size", 0, r"pose.batch_size must be >= 1; got 0"),
    ("descriptor.batch_size", 0, r"descriptor.batch_size must be >= 1"),
    ("data.image_size", 40, r"image_size must be a multiple of 16 .*got 40"),
    ("data.image_size", 0, r"image_size must be >= 1"),
    ("pose.learning_rate", 0.0, r"pose.learning_rate must be a number > 0"),
])
def test_bad_config_values_fail_before_any_work(tmp_path, field, value, match):
    config = smoke.get_config()
    section, _, leaf = field.rpartition(".")
    config[section][leaf] = value
    workdir = tmp_path / "run"
    with pytest.raises(ConfigError, match=match):
        pipeline.train_and_evaluate(config, workdir)
    assert not workdir.exists()


def test_unknown_keys_in_a_stored_config_are_an_error(tmp_path):
    workdir = _stored_workdir(tmp_path)
    stored = json.loads((workdir / "config.json").read_text())
    stored["pose"]["stepz"] = 10
    stored["colour"] = "red"
    (workdir / "config.json").write_text(json.dumps(stored))
    with pytest.raises(ConfigError, match=r"unknown config field\(s\) \['colour', 'pose.stepz'\]"):
        load_config(workdir)
    stored = json.loads((workdir / "config.json").read_text())
    del stored["colour"], stored["pose"]["stepz"]
    stored["descriptor"]["loss_kwargs"]["my_loss"] = {"alpha": 1.0}  # free-form kwargs
    (workdir / "config.json").write_text(json.dumps(stored))
    assert load_config(workdir).descriptor.loss_kwargs.my_loss.alpha == 1.0


# ----------------------------------------------------------------------------- checkpoints


def test_bit_flipped_checkpoint_names_its_step(tmp_path):
    rng = np.random.default_rng(0)
    # Large enough that Orbax keeps it as raw chunks, where a flipped bit used to load
    # silently as another number.
    states = {step: {"w": rng.normal(size=(256, 256)).astype(np.float32),
                     "b": np.full(256, step, np.float32)} for step in (1, 2)}
    ckpt = Checkpointer(tmp_path, "s")
    for step, state in states.items():
        ckpt.save(step, state, {"step": step})
    ckpt.close()
    files = [p for p in (ckpt.directory / "2" / "state").rglob("*") if p.is_file()
             and p.parent.name == "d"]
    victim = max(files, key=lambda p: p.stat().st_size)
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x10
    victim.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"checkpoint step 2 .* fails its checksum: "
                                              r"state/(.*/)?d/"):
        Checkpointer(tmp_path, "s").restore(states[2])
    restored, _ = Checkpointer(tmp_path, "s").restore(states[1], step=1)  # intact: restores
    np.testing.assert_array_equal(restored["w"], states[1]["w"])


# ----------------------------------------------------------------------------- idempotent


def _loop_with_eval(workdir, steps):
    model = tiny_training.TinyNet(nnx.Rngs(0))
    tx = make_optimizer("adam", 1e-2, steps=steps)
    graphdef, state = create_train_state(model, tx, jax.random.key(42))
    writer = MetricWriter(workdir)
    try:
        run_loop(stage="tiny", state=state,
                 train_step=make_train_step(graphdef=graphdef, tx=tx,
                                            loss_fn=tiny_training.loss_fn),
                 batch_fn=tiny_training.batch_fn,
                 loop=LoopConfig(num_steps=steps, log_every=2, checkpoint_every=2,
                                 progress=False),
                 checkpointer=Checkpointer(workdir, "tiny"), writer=writer, meta={},
                 eval_fn=lambda st: {"score": float(st.step)})
    finally:
        writer.close()


def test_rerun_of_a_finished_stage_adds_no_rows(tmp_path):
    _loop_with_eval(tmp_path, 4)
    rows = read_metrics(tmp_path)
    _loop_with_eval(tmp_path, 4)
    assert read_metrics(tmp_path) == rows
    assert [r["step"] for r in rows if "val_score" in r] == [4]
    _loop_with_eval(tmp_path, 6)  # extended: trains on and evaluates the new end once
    evals = [(r["step"], r["val_score"]) for r in read_metrics(tmp_path) if "val_score" in r]
    assert evals == [(4, 4.0), (6, 6.0)]


# Over 30 s on 2 cores: two real pipeline runs on one workdir (stage 1 alone with its
# evaluations, then `all` resuming there); that sequence is what is tested, so it cannot be
# read from a workdir trained once for all (conftest's smoke_trained).
@pytest.mark.slow
def test_stages_descriptor_then_all_on_one_workdir(tmp_path):
    config = smoke.get_config()
    config.descriptor.steps = config.pose.steps = 2
    config.descriptor.eval_every = 1
    pipeline.train_and_evaluate(config, tmp_path, evaluate=False, stages="descriptor")
    first = read_metrics(tmp_path)
    assert Checkpointer(tmp_path, "pose").latest_step() is None
    pipeline.train_and_evaluate(config, tmp_path, evaluate=False, stages="all")
    rows = read_metrics(tmp_path)
    assert rows[:len(first)] == first
    assert [r["stage"] for r in rows[len(first):]] and all(
        r["stage"] == "pose" for r in rows[len(first):]), "stage 1 was trained or evaluated again"
    assert Checkpointer(tmp_path, "pose").latest_step() == 2
    assert not (tmp_path / LOCK_NAME).exists()
