"""Training machinery: optimisers by name, the pure step, the loop, checkpoints, resume."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from mvkp_jax.train import augment
from mvkp_jax.train.checkpoint import Checkpointer, CheckpointError
from mvkp_jax.train.loop import LoopConfig, NonFiniteLossError, run_loop
from mvkp_jax.train.optim import OPTIMIZERS, SCHEDULES, make_optimizer
from mvkp_jax.train.state import create_train_state, make_train_step, with_frozen
from mvkp_jax.train.writer import MetricWriter, read_metrics

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "tests" / "scripts" / "tiny_training.py"
sys.path.insert(0, str(SCRIPT.parent))
import kill_point
import tiny_training  # noqa: E402


def test_unknown_optimizer_and_schedule_list_valid_names():
    with pytest.raises(ValueError, match="valid names.*adam"):
        make_optimizer("adamx", 1e-3, steps=10)
    with pytest.raises(ValueError, match="valid names.*cosine"):
        make_optimizer("adam", 1e-3, steps=10, schedule="linear_warmup")
    with pytest.raises(ValueError, match="learning_rate"):
        make_optimizer("adam", 0.0, steps=10)
    assert {"adam", "adamw", "sgd"} <= set(OPTIMIZERS) and "step" in SCHEDULES


def test_step_schedule_is_the_authors_decay():
    schedule = SCHEDULES["step"](1.0, 100, every=20, factor=0.1)
    assert [float(schedule(s)) for s in (0, 19, 20, 39, 40)] == pytest.approx(
        [1.0, 1.0, 0.1, 0.1, 0.01])


def test_cosine_warmup_from_the_command_line_reaches_the_optimizer(monkeypatch):
    from absl import flags
    from ml_collections import config_flags

    argv = ["train", f"--config={REPO / 'experiments/configs/smoke.py'}",
            "--config.pose.schedule_kwargs.warmup=4", "--config.pose.steps=20"]
    monkeypatch.setattr(sys, "argv", argv)  # config_flags reads the overrides it defines here
    holder = flags.FlagValues()
    config_flags.DEFINE_config_file("config", argv[1].split("=", 1)[1], flag_values=holder)
    holder(argv)
    section = holder.config.pose
    schedule = SCHEDULES[section.schedule](1e-3, section.steps, **section.schedule_kwargs)
    # Hand-derived: a linear ramp 0 -> lr over 4 steps, then cosine over the other 16 to lr/100.
    expected = [0.0, 2.5e-4, 5e-4, 1e-3, 1e-3 * (0.01 + 0.99 * 0.5 * (1 + np.cos(np.pi * 8 / 16)))]
    assert [float(schedule(t)) for t in (0, 1, 2, 4, 12)] == pytest.approx(expected)
    tx = make_optimizer("adam", 1e-3, steps=section.steps, schedule=section.schedule,
                        schedule_kwargs=section.schedule_kwargs)
    params = {"w": jnp.ones(3)}
    updates, _ = tx.update({"w": jnp.ones(3)}, tx.init(params), params)
    np.testing.assert_array_equal(np.asarray(updates["w"]), 0.0)  # step 0 of the ramp: lr 0


def test_sgd_step_matches_hand_update():
    model = nnx.Linear(2, 1, rngs=nnx.Rngs(0))
    tx = make_optimizer("sgd", 0.1, steps=1, momentum=0.0)
    graphdef, state = create_train_state(model, tx, jax.random.key(0))
    w0 = np.asarray(state.params["kernel"].get_value())
    b0 = np.asarray(state.params["bias"].get_value())
    x = np.array([[1.0, 2.0]], np.float32)

    def loss_fn(m, batch, key):
        return jnp.sum(m(batch["x"])), {}

    step = make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn, donate=False)
    new, metrics = step(state, {"x": x})
    # d(sum(x W + b))/dW = x^T, /db = 1.
    np.testing.assert_allclose(new.params["kernel"].get_value(), w0 - 0.1 * x.T, rtol=1e-6)
    np.testing.assert_allclose(new.params["bias"].get_value(), b0 - 0.1, rtol=1e-6)
    assert int(new.step) == 1
    np.testing.assert_allclose(metrics["grad_norm"], np.sqrt(1 + 4 + 1), rtol=1e-6)


def test_train_step_compiles_once():
    model = tiny_training.TinyNet(nnx.Rngs(0))
    tx = make_optimizer("adam", 1e-2, steps=5)
    graphdef, state = create_train_state(model, tx, jax.random.key(1))
    step = make_train_step(graphdef=graphdef, tx=tx, loss_fn=tiny_training.loss_fn)
    for s in range(3):
        state, _ = step(state, tiny_training.batch_fn(s))
    assert step._cache_size() == 1


def test_frozen_subtree_never_changes():
    class Two(nnx.Module):
        def __init__(self, rngs):
            self.encoder = nnx.Linear(2, 2, rngs=rngs)
            self.head = nnx.Linear(2, 1, rngs=rngs)

    model = Two(nnx.Rngs(0))
    _, params, _ = nnx.split(model, nnx.Param, ...)
    tx = with_frozen(optax.chain(optax.add_decayed_weights(0.1), optax.adam(0.1)), params,
                     ("encoder",))
    graphdef, state = create_train_state(model, tx, jax.random.key(0))

    def loss_fn(m, batch, key):
        return jnp.sum(m.head(m.encoder(batch["x"])) ** 2), {}

    step = make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn, donate=False)
    new = state
    for _ in range(3):
        new, _ = step(new, {"x": np.ones((3, 2), np.float32)})
    np.testing.assert_array_equal(new.params["encoder"]["kernel"].get_value(),
                                  state.params["encoder"]["kernel"].get_value())
    assert not np.allclose(new.params["head"]["kernel"].get_value(),
                           state.params["head"]["kernel"].get_value())


def test_nan_loss_stops_with_the_step(tmp_path):
    model = nnx.Linear(1, 1, rngs=nnx.Rngs(0))
    tx = make_optimizer("sgd", 0.1, steps=10)
    graphdef, state = create_train_state(model, tx, jax.random.key(0))

    def loss_fn(m, batch, key):
        return jnp.sum(m(batch["x"])) * batch["scale"], {}

    step = make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn)
    batches = lambda s: {"x": np.ones((1, 1), np.float32),  # noqa: E731
                         "scale": np.float32(np.nan if s == 2 else 1.0)}
    with pytest.raises(NonFiniteLossError, match="at step 3"):
        run_loop(stage="nan", state=state, train_step=step, batch_fn=batches,
                 loop=LoopConfig(num_steps=10, checkpoint_every=100, progress=False),
                 checkpointer=Checkpointer(tmp_path, "nan"), writer=MetricWriter(tmp_path),
                 meta={})


def _final_leaves(workdir: Path) -> list[np.ndarray]:
    with np.load(workdir / "final.npz") as f:
        return [f[k] for k in sorted(f.files, key=lambda k: int(k.split("_")[1]))]


def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    steps, pause_at = 12, 8
    tiny_training.train(tmp_path / "straight", steps)
    expected = _final_leaves(tmp_path / "straight")

    killed, cue, log = tmp_path / "killed", tmp_path / "cue", tmp_path / "child.log"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, str(SCRIPT), str(killed), str(steps),
                                 str(pause_at), str(cue)],
                                env=env, stdout=out, stderr=subprocess.STDOUT)
    # Killed at a fixed point: steps 7 and 8 are done but only step 6 is committed.
    kill_point.wait_then_kill(proc, cue, timeout=300, log=log)
    assert Checkpointer(killed, "tiny").latest_step() == 6
    assert not (killed / "final.npz").exists()

    resumed = subprocess.run([sys.executable, str(SCRIPT), str(killed), str(steps)], env=env,
                             check=False, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    got = _final_leaves(killed)
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    # Steps 7 and 8 were logged before the kill and again by the resumed run, from step 6:
    # read_metrics keeps the resumed run's rows and drops the ones they supersede.
    steps_logged = [r["step"] for r in read_metrics(killed, "tiny") if "loss" in r]
    assert steps_logged == list(range(1, steps + 1))
    raw = [json.loads(line)["step"] for line in (killed / "metrics.jsonl").read_text().splitlines()
           if "loss" in json.loads(line)]
    assert raw[:pause_at] == list(range(1, pause_at + 1))  # the file itself keeps every row


def test_incomplete_and_corrupt_checkpoints(tmp_path):
    tiny_training.train(tmp_path, 6)
    ckpt = Checkpointer(tmp_path, "tiny")
    assert ckpt.latest_step() == 6
    # A save interrupted before Orbax's final rename leaves a temporary directory.
    (ckpt.directory / "9.orbax-checkpoint-tmp-1234").mkdir()
    assert Checkpointer(tmp_path, "tiny").latest_step() == 6
    # Damage the newest checkpoint's array data.
    for path in (ckpt.directory / "6").rglob("*"):
        if path.is_file() and "meta" not in str(path):
            path.write_bytes(b"garbage")
    model = tiny_training.TinyNet(nnx.Rngs(0))
    tx = make_optimizer("adam", 1e-2, steps=6, schedule="cosine")
    _, target = create_train_state(model, tx, jax.random.key(42))
    with pytest.raises(CheckpointError, match=r"tiny[/\\]6"):
        Checkpointer(tmp_path, "tiny").restore(target)
    with pytest.raises(CheckpointError, match="no checkpoint directory"):
        Checkpointer(tmp_path, "missing").restore(target)


def test_color_scale_and_resize_augmentations():
    images = jax.random.uniform(jax.random.key(0), (4, 8, 8, 3)) * 0.5
    key = jax.random.key(3)
    scaled = augment.color_scale(key, images, prob=1.0, value_range=(0.8, 1.2))
    ratio = np.asarray(scaled / images)
    # One factor per image and channel, within the range.
    np.testing.assert_allclose(ratio, ratio[:, :1, :1, :].repeat(8, 1).repeat(8, 2), rtol=1e-5)
    assert ratio.min() >= 0.8 - 1e-6 and ratio.max() <= 1.2 + 1e-6
    assert np.array_equal(augment.color_scale(key, images, prob=0.0, value_range=(0.8, 1.2)),
                          images)
    assert np.array_equal(augment.down_up_resize(key, images, prob=0.0, fractions=(0.5,)),
                          images)
    smooth = augment.down_up_resize(key, images, prob=1.0, fractions=(0.25,))
    assert smooth.shape == images.shape
    # Down-up resizing removes high frequencies: neighbouring pixels get closer.
    tv = lambda x: float(jnp.abs(jnp.diff(x, axis=1)).mean())  # noqa: E731
    assert tv(smooth) < 0.7 * tv(images)
