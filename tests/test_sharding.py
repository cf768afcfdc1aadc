"""Data-parallel training on a mesh equals single-device training; multi-host on localhost.

Device counts are fixed when JAX initialises, so the sharded runs are subprocesses with fake
CPU devices (``jax_num_cpu_devices``); the single-device references run in this process.
"""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from mvkp_jax import distributed
from mvkp_jax.train import sharding
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.state import make_train_step
from mvkp_jax.train.writer import MetricWriter, NullWriter, read_metrics

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "tests" / "scripts" / "two_process_training.py"
sys.path.insert(0, str(SCRIPT.parent))
import tiny_training
import two_process_training as tpt

ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
STEPS = 5


def _single_device_run(num_steps: int, batch_size: int):
    """(final leaves, per-step losses) of the plain ``make_train_step`` on one device."""
    graphdef, state, tx = tpt.build(num_steps)
    step = make_train_step(graphdef=graphdef, tx=tx, loss_fn=tiny_training.loss_fn)
    losses = []
    for s in range(num_steps):
        state, metrics = step(state, tpt.global_batch(s, batch_size))
        losses.append(float(metrics["loss"]))
    return state, jax.tree.leaves((state.params, state.rest, state.opt_state)), losses


def _final_leaves(workdir: Path) -> list[np.ndarray]:
    with np.load(workdir / "final.npz") as f:
        return [f[k] for k in sorted(f.files, key=lambda k: int(k.split("_")[1]))]


def _assert_leaves_close(got, want):
    # atol: the dense bias feeding BatchNorm has a gradient that is zero up to rounding, so its
    # value and momentum are ~1e-7 noise that depends on the reduction order.
    assert len(got) == len(want)
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, np.asarray(b), rtol=2e-5, atol=1e-5)


def test_sharded_run_equals_single_device(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path), str(STEPS),
                           "--cpu_devices", "4", "--global_batch", "8"],
                          env=ENV, check=False, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "4 devices, per-device batch 2" in proc.stdout
    _, want, want_losses = _single_device_run(STEPS, 8)
    # BatchNorm statistics stay global under jit, so even its running averages agree.
    _assert_leaves_close(_final_leaves(tmp_path), want)
    got_losses = [r["loss"] for r in read_metrics(tmp_path, "sharded")]
    np.testing.assert_allclose(got_losses, want_losses, rtol=2e-5)


FOUR_DEVICE_CHECKS = """
import json, jax, numpy as np
jax.config.update("jax_num_cpu_devices", 4)
from mvkp_jax.train import sharding
import tiny_training, two_process_training as tpt
mesh = sharding.make_data_mesh()
out = {"devices": mesh.devices.size, "per_device": sharding.per_device_batch(8, mesh)}
b = sharding.shard_batch(tpt.global_batch(0, 8), mesh)
out["shards"] = sorted({tuple(s.data.shape) for s in b["x"].addressable_shards})
out["global"] = list(b["x"].shape)
out["rows_match"] = bool(np.array_equal(np.asarray(b["x"]), tpt.global_batch(0, 8)["x"]))
errors = {}
for name, call in [
        ("per_device", lambda: sharding.per_device_batch(6, mesh)),
        ("shard", lambda: sharding.shard_batch({"y": np.zeros(8), "x": np.zeros((6, 4))}, mesh)),
        ("step", lambda: step(state, tpt.global_batch(0, 6)))]:
    graphdef, state, tx = tpt.build(2)
    step = sharding.make_sharded_train_step(graphdef=graphdef, tx=tx,
                                            loss_fn=tiny_training.loss_fn, mesh=mesh)
    try:
        call()
    except ValueError as err:
        errors[name] = str(err)
out["errors"] = errors
graphdef, state, tx = tpt.build(3)
step = sharding.make_sharded_train_step(graphdef=graphdef, tx=tx, loss_fn=tiny_training.loss_fn,
                                        mesh=mesh)
state = sharding.replicate_state(state, mesh)
for s in range(3):
    state, metrics = step(state, tpt.global_batch(s, 8))  # host batches go through shard_batch
out["compiles"] = step.jitted._cache_size()
out["state_replicated"] = all(x.sharding.is_fully_replicated for x in jax.tree.leaves(state))
print(json.dumps(out))
"""


def test_batch_split_compile_once_and_indivisible_batch_error():
    proc = subprocess.run([sys.executable, "-c", FOUR_DEVICE_CHECKS], cwd=SCRIPT.parent,
                          env=ENV, check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["devices"] == 4 and out["per_device"] == 2
    assert out["shards"] == [[2, 4]] and out["global"] == [8, 4] and out["rows_match"]
    assert out["compiles"] == 1 and out["state_replicated"]
    errors = out["errors"]
    assert set(errors) == {"per_device", "shard", "step"}, errors
    assert "6" in errors["per_device"] and "4 devices" in errors["per_device"]
    assert "batch['x'] has 6 rows" in errors["shard"]
    assert "batch['x'] has 6 rows" in errors["step"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch_two_processes(workdir: Path, num_steps: int) -> list[str]:
    """Run the script as processes 0 and 1 on localhost; returns their logs."""
    port = _free_port()
    logs = [workdir.parent / f"{workdir.name}_{num_steps}_process_{i}.log" for i in range(2)]
    procs = []
    for pid in range(2):
        with open(logs[pid], "w") as log:
            procs.append(subprocess.Popen(
                [sys.executable, str(SCRIPT), str(workdir), str(num_steps),
                 "--num_processes", "2", "--process_id", str(pid), "--port", str(port),
                 "--global_batch", "8"], env=ENV, stdout=log, stderr=subprocess.STDOUT))
    try:
        codes = [p.wait(timeout=180) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    text = [log.read_text() for log in logs]
    # No skip: the JAX this project requires (>= 0.11) runs multi-process CPU collectives, so
    # any failure here is a real failure of the only multi-host resume test.
    assert codes == [0, 0], "\n".join(t[-2000:] for t in text)
    for pid, t in enumerate(text):
        assert f"process {pid}/2: 2 devices, per-device batch 4" in t
    return text


def test_two_process_run_writes_one_checkpoint_and_resumes(tmp_path):
    run, first = tmp_path / "run", 3

    def checkpoints():
        return sorted(int(p.name) for p in (run / "checkpoints" / tpt.STAGE).iterdir())

    _launch_two_processes(run, first)
    assert checkpoints() == [first]  # one checkpoint, written together by both processes
    _launch_two_processes(run, STEPS)  # resumes from step 3 (a multi-host restore)
    assert checkpoints() == [first, STEPS]
    # Process 1's writer is a NullWriter, and the second launch resumed instead of restarting:
    # one record per step.
    records = read_metrics(run)
    assert [r["step"] for r in records] == list(range(1, STEPS + 1))
    ref_state, want, want_losses = _single_device_run(STEPS, 8)
    np.testing.assert_allclose([r["loss"] for r in records], want_losses, rtol=2e-5)
    _assert_leaves_close(_final_leaves(run), want)
    restored, meta = Checkpointer(run, tpt.STAGE).restore(ref_state)
    assert meta["processes"] == 2 and meta["step"] == STEPS
    _assert_leaves_close(jax.tree.leaves((restored.params, restored.rest, restored.opt_state)),
                         want)


def test_single_process_helpers(tmp_path):
    mesh = sharding.make_data_mesh()
    assert mesh.axis_names == ("data",) and mesh.devices.size == jax.device_count()
    assert sharding.data_sharding(mesh).spec == jax.sharding.PartitionSpec("data")
    assert sharding.replicated(mesh).is_fully_replicated
    assert sharding.per_device_batch(8 * jax.device_count(), mesh) == 8
    with pytest.raises(ValueError, match="positive multiple"):
        sharding.per_device_batch(0, mesh)
    with pytest.raises(ValueError, match="batch\\['s'\\] has a scalar"):
        sharding.shard_batch({"s": np.float32(1.0)}, mesh)
    rep = sharding.shard_batch({"t": np.ones((3, 2))}, mesh, replicated_keys=("t",))["t"]
    assert rep.sharding.is_fully_replicated and rep.shape == (3, 2)
    assert sharding.is_primary()
    assert type(sharding.make_writer(tmp_path)) is MetricWriter
    assert isinstance(NullWriter(), MetricWriter)
    with pytest.raises(ValueError, match="must all be given"):
        sharding.initialize_distributed("127.0.0.1:1", None, None)


def test_distributed_flags_defined_once():
    from absl import flags
    distributed.define_flags()
    distributed.define_flags()  # a second call must not raise DuplicateFlagError
    for name in ("distributed", "coordinator_address", "num_processes", "process_id"):
        assert name in flags.FLAGS
    fv = flags.FlagValues()
    for name in ("distributed", "coordinator_address", "num_processes", "process_id"):
        fv[name] = flags.FLAGS[name]
    fv(["prog", "--coordinator_address=10.0.0.1:1234", "--num_processes=4", "--process_id=3"])
    assert (fv.coordinator_address, fv.num_processes, fv.process_id) == ("10.0.0.1:1234", 4, 3)
