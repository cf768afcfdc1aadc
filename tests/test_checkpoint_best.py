"""The best checkpoint: which step it keeps for a scripted validation metric, that its value
carries over a resume, and that inference loads it by default."""

import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import nnx

from experiments.configs import smoke
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.keypoints import get_schema
from mvkp_jax.model_config import pose_model_config
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.experiment_state import abstract_train_state
from mvkp_jax.train.loop import LoopConfig, run_loop
from mvkp_jax.train.optim import make_optimizer
from mvkp_jax.train.state import create_train_state, make_train_step
from mvkp_jax.train.writer import MetricWriter
from mvkp_jax.workdir import save_config

sys.path.insert(0, str(Path(__file__).resolve().parent / "scripts"))
import tiny_training


def _best_steps(checkpointer: Checkpointer) -> list[int]:
    return sorted(int(p.name) for p in checkpointer.best_directory.iterdir() if p.name.isdigit())


def _marked_state(step: int) -> dict[str, np.ndarray]:
    return {"w": np.full((3,), float(step), np.float32), "b": np.arange(2) + step}


# values[i] is the metric at step i + 1; kept[i] says whether step i + 1 beat every earlier one
# (worked out by hand). A tie with the best so far does not replace it.
@pytest.mark.parametrize("mode, values, kept, best", [
    ("min", [5.0, 3.0, 4.0, 2.5, 2.7, 2.5], [1, 1, 0, 1, 0, 0], 4),
    ("max", [0.1, 0.4, 0.3, 0.45, 0.2, 0.45], [1, 1, 0, 1, 0, 0], 4),
    ("min", [1.0, 2.0, 3.0], [1, 0, 0], 1),
])
def test_save_best_keeps_the_best_step(tmp_path, mode, values, kept, best):
    checkpointer = Checkpointer(tmp_path, "stage")
    got = [checkpointer.save_best(step, _marked_state(step), {"step": step}, value, mode=mode)
           for step, value in enumerate(values, start=1)]
    assert got == [bool(k) for k in kept]
    assert checkpointer.best_value == values[best - 1]
    assert _best_steps(checkpointer) == [best]
    state, meta = Checkpointer(tmp_path, "stage").restore(_marked_state(0), best=True)
    np.testing.assert_array_equal(state["w"], _marked_state(best)["w"])
    np.testing.assert_array_equal(state["b"], _marked_state(best)["b"])
    assert meta["step"] == best and meta["best_value"] == values[best - 1]
    assert not checkpointer.directory.exists()  # the best never touches the last-n directory


# Validation MedErr by step. Steps 5..8 are all worse than step 2, but step 5 beats everything
# after the interruption at step 4: a run that forgot the best value would keep it.
SCRIPTED = {1: 5.0, 2: 2.0, 3: 3.0, 4: 4.0, 5: 3.0, 6: 2.5, 7: 6.0, 8: 7.0}


def _tiny_run(workdir: Path, batch_fn, evaluated: list[int], num_steps: int = 8):
    model = tiny_training.TinyNet(nnx.Rngs(0))
    tx = make_optimizer("adam", 1e-2, steps=num_steps)
    graphdef, state = create_train_state(model, tx, jax.random.key(42))

    def eval_fn(st):
        evaluated.append(int(st.step))
        return {"med_err": SCRIPTED[int(st.step)], "acc_pi_6": 0.5}

    checkpointer = Checkpointer(workdir, "tiny")
    run_loop(stage="tiny", state=state,
             train_step=make_train_step(graphdef=graphdef, tx=tx, loss_fn=tiny_training.loss_fn),
             batch_fn=batch_fn,
             loop=LoopConfig(num_steps=num_steps, eval_every=1, checkpoint_every=100,
                             best_metric="med_err", progress=False),
             checkpointer=checkpointer, writer=MetricWriter(workdir), meta={}, eval_fn=eval_fn)
    return checkpointer


def test_best_value_carries_over_on_resume(tmp_path):
    def interrupted_at_4(step):
        if step == 4:
            raise KeyboardInterrupt
        return tiny_training.batch_fn(step)

    evaluated = []
    with pytest.raises(KeyboardInterrupt):
        _tiny_run(tmp_path, interrupted_at_4, evaluated)
    assert evaluated == [1, 2, 3, 4]
    assert Checkpointer(tmp_path, "tiny").latest_step() == 4  # saved on the interrupt
    assert _best_steps(Checkpointer(tmp_path, "tiny")) == [2]

    resumed = _tiny_run(tmp_path, tiny_training.batch_fn, evaluated)  # a fresh Checkpointer
    assert evaluated == [1, 2, 3, 4, 5, 6, 7, 8]  # resumed at step 5, not restarted
    assert resumed.best_value == 2.0
    assert _best_steps(resumed) == [2]
    meta = Checkpointer(tmp_path, "tiny").read_meta(best=True)
    assert meta["step"] == 2 and meta["best_value"] == 2.0


# ----------------------------------------------------------------------------- inference


def _random_state(config, seed: int, step: int):
    """A pose train state of the smoke config's shapes with random values (no training)."""
    model = nnx.eval_shape(lambda: CorrespondencePoseModel(pose_model_config(config),
                                                           rngs=nnx.Rngs(0)))
    abstract = abstract_train_state(config, model, "pose")
    rng = np.random.default_rng(seed)

    def fill(leaf):
        if np.issubdtype(leaf.dtype, np.floating):  # positive: valid BatchNorm variances
            return rng.uniform(0.5, 1.5, leaf.shape).astype(leaf.dtype)
        return np.zeros(leaf.shape, leaf.dtype)

    state = jax.tree.map(fill, abstract)
    return state.replace(step=np.asarray(step, state.step.dtype))


def _write_workdir(workdir: Path, *, with_best: bool):
    """config.json, templates.npz, a last pose checkpoint (step 4) and maybe a best (step 2)."""
    config = smoke.get_config()
    save_config(config, workdir)
    m, s = int(config.model.num_views), int(config.data.image_size)
    n = get_schema(config.category).num_keypoints
    rng = np.random.default_rng(0)
    np.savez(workdir / "templates.npz",
             image=rng.uniform(size=(m, s, s, 3)).astype(np.float32),
             keypoints=rng.uniform(4, s - 4, size=(m, n, 2)).astype(np.float32),
             visibility=np.ones((m, n), bool),
             angles=np.stack([np.arange(m) * 360.0 / m, np.full(m, 10.0), np.zeros(m)], -1))
    last, best = _random_state(config, 1, 4), _random_state(config, 2, 2)
    checkpointer = Checkpointer(workdir, "pose")
    checkpointer.save(4, last, {"step": 4})
    if with_best:
        assert checkpointer.save_best(2, best, {"step": 2}, 10.0)
    checkpointer.close()
    return last, best


def _params(model: nnx.Module) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(nnx.split(model, nnx.Param, ...)[1])]


def _assert_same(got: list[np.ndarray], state) -> None:
    want = jax.tree.leaves(state.params)
    assert len(got) == len(want)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, np.asarray(b))


def test_from_checkpoint_loads_the_best_by_default(tmp_path):
    last, best = _write_workdir(tmp_path, with_best=True)
    # The two states differ everywhere, so matching one of them identifies the checkpoint.
    assert not np.allclose(jax.tree.leaves(last.params)[0], jax.tree.leaves(best.params)[0])
    _assert_same(_params(PoseEstimator.from_checkpoint(tmp_path).model), best)
    _assert_same(_params(PoseEstimator.from_checkpoint(tmp_path, best=False).model), last)


def test_from_checkpoint_without_a_best_loads_the_last(tmp_path):
    last, _ = _write_workdir(tmp_path, with_best=False)
    _assert_same(_params(PoseEstimator.from_checkpoint(tmp_path).model), last)
