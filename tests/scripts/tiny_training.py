"""A tiny but real training run (the project's loop, step and checkpointer) for resume tests.

  python tests/scripts/tiny_training.py WORKDIR NUM_STEPS [SLEEP_PER_STEP]

Writes WORKDIR/final.npz with the final parameters when it finishes.
"""

import sys
import time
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


def train(workdir: Path, num_steps: int, sleep: float = 0.0):
    model = TinyNet(nnx.Rngs(0))
    tx = make_optimizer("adam", 1e-2, steps=num_steps, schedule="cosine")
    graphdef, state = create_train_state(model, tx, jax.random.key(42))
    step_fn = make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn)

    def slow_batch(step):
        time.sleep(sleep)
        return batch_fn(step)

    state = run_loop(stage="tiny", state=state, train_step=step_fn, batch_fn=slow_batch,
                     loop=LoopConfig(num_steps=num_steps, log_every=1, checkpoint_every=3,
                                     progress=False),
                     checkpointer=Checkpointer(workdir, "tiny", keep=2),
                     writer=MetricWriter(workdir), meta={"test": True})
    leaves = jax.tree.leaves((state.params, state.rest, state.opt_state))
    np.savez(workdir / "final.npz", *[np.asarray(x) for x in leaves])
    return state


if __name__ == "__main__":
    train(Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]) if len(sys.argv) > 3 else 0.0)
