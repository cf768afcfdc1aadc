"""A tiny but real training run (the project's loop, step and checkpointer) for resume tests.

  python tests/scripts/tiny_training.py WORKDIR NUM_STEPS [PAUSE_AT CUE_FILE]

Writes WORKDIR/final.npz with the final parameters when it finishes. With PAUSE_AT, the run
stops when it asks for the batch of step PAUSE_AT (steps 1..PAUSE_AT done, checkpoints every
3 steps committed), writes CUE_FILE and waits to be killed (``kill_point``).
"""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.loop import LoopConfig, run_loop
from mvkp_jax.train.optim import make_optimizer
from mvkp_jax.train.state import create_train_state, make_train_step
from mvkp_jax.train.writer import MetricWriter

sys.path.insert(0, str(Path(__file__).resolve().parent))
import kill_point


class TinyNet(nnx.Module):
    def __init__(self, rngs):
        self.dense = nnx.Linear(4, 8, rngs=rngs)
        self.bn = nnx.BatchNorm(8, rngs=rngs)
        self.out = nnx.Linear(8, 1, rngs=rngs)
        self.dropout = nnx.Dropout(0.3)

    def __call__(self, x, *, train, key):
        h = jax.nn.relu(self.bn(self.dense(x), use_running_average=not train))
        return self.out(self.dropout(h, deterministic=not train, rngs=key))


def loss_fn(model, batch, key):
    pred = model(batch["x"], train=True, key=key)[:, 0]
    return jnp.mean((pred - batch["y"]) ** 2), {}


def batch_fn(step):
    rng = np.random.default_rng([0, step])
    x = rng.normal(size=(16, 4)).astype(np.float32)
    return {"x": x, "y": (x @ np.array([1.0, -2.0, 0.5, 3.0], np.float32))}


def train(workdir: Path, num_steps: int, *, pause_at: int | None = None,
          cue: Path | None = None):
    model = TinyNet(nnx.Rngs(0))
    tx = make_optimizer("adam", 1e-2, steps=num_steps, schedule="cosine")
    graphdef, state = create_train_state(model, tx, jax.random.key(42))
    step_fn = make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn)

    def batches(step):
        if step == pause_at:
            kill_point.pause_here(cue, f"asked for the batch of step {step}")
        return batch_fn(step)

    state = run_loop(stage="tiny", state=state, train_step=step_fn, batch_fn=batches,
                     loop=LoopConfig(num_steps=num_steps, log_every=1, checkpoint_every=3,
                                     progress=False),
                     checkpointer=Checkpointer(workdir, "tiny", keep=2),
                     writer=MetricWriter(workdir), meta={"test": True})
    leaves = jax.tree.leaves((state.params, state.rest, state.opt_state))
    np.savez(workdir / "final.npz", *[np.asarray(x) for x in leaves])
    return state


if __name__ == "__main__":
    pause = {"pause_at": int(sys.argv[3]), "cue": Path(sys.argv[4])} if len(sys.argv) > 3 else {}
    train(Path(sys.argv[1]), int(sys.argv[2]), **pause)
