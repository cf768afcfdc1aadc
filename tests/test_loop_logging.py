"""run_loop logs window means and does not wait for the device between logging steps."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mvkp_jax.train.averaging import WindowMean
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.loop import LoopConfig, NonFiniteLossError, run_loop
from mvkp_jax.train.optim import make_optimizer
from mvkp_jax.train.state import create_train_state, make_train_step
from mvkp_jax.train.writer import MetricWriter, read_metrics


def _values(step: int) -> float:
    return float((step + 1) ** 2)  # distinct per step, so a wrong window shows


def _loop_parts(loss_of_batch, **step_kwargs):
    model = nnx.Linear(1, 1, rngs=nnx.Rngs(0))
    tx = make_optimizer("sgd", 0.1, steps=100)
    graphdef, state = create_train_state(model, tx, jax.random.key(0))

    def loss_fn(m, batch, key):
        # The loss does not depend on the parameters' values: the logged numbers are known.
        loss = 0.0 * jnp.sum(m.kernel.get_value()) + loss_of_batch(batch)
        return loss, {"v_squared": batch["v"] ** 2, "per_example": jnp.ones(3)}

    return state, make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn, **step_kwargs)


def _run(tmp_path, state, step_fn, num_steps, log_every, batch_fn=None, checkpoint_every=100):
    batch_fn = batch_fn or (lambda s: {"v": np.float32(_values(s))})
    return run_loop(stage="w", state=state, train_step=step_fn, batch_fn=batch_fn,
                    loop=LoopConfig(num_steps=num_steps, log_every=log_every,
                                    checkpoint_every=checkpoint_every, progress=False),
                    checkpointer=Checkpointer(tmp_path, "w"), writer=MetricWriter(tmp_path),
                    meta={})


def test_logged_metrics_are_window_means_with_an_uneven_last_window(tmp_path):
    state, step_fn = _loop_parts(lambda b: b["v"])
    _run(tmp_path, state, step_fn, num_steps=7, log_every=3)
    records = read_metrics(tmp_path, "w")
    assert [r["step"] for r in records] == [3, 6, 7]
    v = np.array([_values(s) for s in range(7)])
    windows = [v[0:3], v[3:6], v[6:7]]  # the last window holds one step
    for rec, w in zip(records, windows):
        assert rec["loss"] == pytest.approx(w.mean(), rel=1e-6)
        assert rec["v_squared"] == pytest.approx((w ** 2).mean(), rel=1e-6)
        assert "per_example" not in rec  # not a scalar: not logged
        assert rec["steps_per_s"] > 0


def test_window_after_resume_starts_at_the_restored_step(tmp_path):
    state, step_fn = _loop_parts(lambda b: b["v"])
    _run(tmp_path, state, step_fn, num_steps=4, log_every=3)  # logs 3 and 4, saves 4
    state, step_fn = _loop_parts(lambda b: b["v"])
    _run(tmp_path, state, step_fn, num_steps=7, log_every=3)  # resumes at 4: logs 6 and 7
    records = read_metrics(tmp_path, "w")
    v = np.array([_values(s) for s in range(7)])
    assert [r["step"] for r in records] == [3, 4, 6, 7]
    expected = [v[0:3].mean(), v[3], v[4:6].mean(), v[6]]
    np.testing.assert_allclose([r["loss"] for r in records], expected, rtol=1e-6)


def test_nan_inside_a_window_stops_with_its_step_and_is_never_saved(tmp_path):
    state, step_fn = _loop_parts(lambda b: b["v"] * b["scale"])
    batches = lambda s: {"v": np.float32(1.0),
                         "scale": np.float32(np.inf if s == 4 else 1.0)}
    # inf at step 5, inside a logging window (8): found at the checkpoint step 6, unsaved.
    with pytest.raises(NonFiniteLossError, match=r"loss is inf at step 5 .*last checkpoint "
                                                 r"is step 3\)"):
        _run(tmp_path, state, step_fn, num_steps=20, log_every=8, batch_fn=batches,
             checkpoint_every=3)
    assert Checkpointer(tmp_path, "w").latest_step() == 3
    assert read_metrics(tmp_path, "w") == []


def test_window_mean_matches_numpy():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(5, 2)).astype(np.float32)
    window = WindowMean()
    for a, b in values:
        window.update({"loss": jnp.float32(a), "other": jnp.float32(b),
                       "count": jnp.int32(2), "curve": jnp.zeros(4)})
    result = window.compute()
    assert result.count == 5 and result.non_finite is None
    assert sorted(result.means) == ["count", "loss", "other"]
    np.testing.assert_allclose([result.means["loss"], result.means["other"]],
                               values.mean(axis=0), rtol=1e-5)
    assert result.means["count"] == 2.0
    window.reset()
    window.update({"loss": jnp.float32(np.nan)})
    assert window.compute().non_finite[0] == 1


def test_no_device_to_host_transfer_between_logging_steps(tmp_path):
    """The loop must not wait for a step's results before the next logging step.

    A step that takes ~0.1 s of device time: if the loop read any of its outputs (a per-step
    ``float(loss)``), they are ready when the next batch is requested. Without a sync the
    host runs ahead and they are not. On an accelerator the transfer guard also catches any
    device-to-host transfer inside the window (on CPU, arrays are read in place and the guard
    does not fire, hence the readiness check).
    """
    num_steps, log_every = 8, 4
    heavy = jnp.asarray(np.random.default_rng(0).normal(size=(384, 384)) / 20, jnp.float32)

    def slow_loss(batch):
        x = jax.lax.fori_loop(0, 60, lambda i, a: jnp.tanh(a @ heavy),
                              jnp.full((384, 384), batch["v"]))
        return batch["v"] + 0.0 * jnp.mean(x)

    state, step_fn = _loop_parts(slow_loss)
    jax.block_until_ready(step_fn(state, {"v": np.float32(0.0)}))  # compile outside the check
    state, step_fn = _loop_parts(slow_loss)
    outputs, ready_when_next_requested = [], {}

    def traced_step(st, batch):
        st, metrics = step_fn(st, batch)
        outputs.append(metrics["loss"])
        return st, metrics

    def batch_fn(s):
        if s % log_every:  # inside a window: the previous step's loss must still be pending
            ready_when_next_requested[s] = outputs[-1].is_ready()
        # The logging step (s + 1) % log_every == 0 transfers; all others must not.
        jax.config.update("jax_transfer_guard_device_to_host",
                          "allow" if (s + 1) % log_every == 0 else "disallow_explicit")
        return {"v": np.float32(_values(s))}

    try:
        _run(tmp_path, state, traced_step, num_steps=num_steps, log_every=log_every,
             batch_fn=batch_fn)
    finally:
        jax.config.update("jax_transfer_guard_device_to_host", "allow")
    assert sorted(ready_when_next_requested) == [1, 2, 3, 5, 6, 7]
    # The last step of each window is requested after log_every - 1 queued steps: even a
    # stalled host finds it pending unless the loop waited for it.
    assert not ready_when_next_requested[3] and not ready_when_next_requested[7], \
        ready_when_next_requested
    v = np.array([_values(s) for s in range(num_steps)])
    np.testing.assert_allclose([r["loss"] for r in read_metrics(tmp_path, "w")],
                               [v[:4].mean(), v[4:].mean()], rtol=1e-6)
