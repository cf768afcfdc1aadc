"""TinyNet trained data-parallel with the project's loop, sharded step and checkpointer.

  python tests/scripts/two_process_training.py WORKDIR NUM_STEPS --cpu_devices 4
  python tests/scripts/two_process_training.py WORKDIR NUM_STEPS --num_processes 2 \
      --process_id {0,1} --port PORT

Every process builds the same initial state, feeds its own contiguous slice of each global
batch (the first ``--global_batch`` rows of ``tiny_training.batch_fn(step)``) and calls the
checkpointer; process 0 alone writes ``metrics.jsonl`` and ``final.npz`` (the final params,
BatchNorm statistics and optimiser state, in ``jax.tree.leaves`` order).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np
from flax import nnx

sys.path.insert(0, str(Path(__file__).resolve().parent))
import tiny_training

STAGE = "sharded"


def build(num_steps: int):
    """(graphdef, state, tx): tiny_training's model and seed with SGD + momentum, constant rate.

    Not Adam: the dense bias feeding BatchNorm has a gradient that is zero up to rounding, and
    Adam divides it by its own RMS, turning summation-order noise (which a sharded reduction
    changes) into learning-rate-sized updates, so sharded and single-device runs would part.
    """
    from mvkp_jax.train.optim import make_optimizer
    from mvkp_jax.train.state import create_train_state

    model = tiny_training.TinyNet(nnx.Rngs(0))
    tx = make_optimizer("sgd", 0.05, steps=num_steps)  # constant: resumable to any length
    graphdef, state = create_train_state(model, tx, jax.random.key(42))
    return graphdef, state, tx


def global_batch(step: int, size: int) -> dict[str, np.ndarray]:
    """The first ``size`` rows of tiny_training's batch of ``step``."""
    return {k: v[:size] for k, v in tiny_training.batch_fn(step).items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("workdir", type=Path)
    parser.add_argument("num_steps", type=int)
    parser.add_argument("--global_batch", type=int, default=8)
    parser.add_argument("--cpu_devices", type=int, default=1)
    parser.add_argument("--num_processes", type=int, default=1)
    parser.add_argument("--process_id", type=int, default=0)
    parser.add_argument("--port", type=int, default=0)
    args = parser.parse_args()

    jax.config.update("jax_platforms", "cpu")
    jax.config.update("jax_num_cpu_devices", args.cpu_devices)  # before JAX initialises
    from mvkp_jax.train import sharding
    if args.num_processes > 1:
        sharding.initialize_distributed(f"127.0.0.1:{args.port}", args.num_processes,
                                        args.process_id, initialization_timeout=60)
    from mvkp_jax.train.checkpoint import Checkpointer
    from mvkp_jax.train.loop import LoopConfig, run_loop

    mesh = sharding.make_data_mesh()
    graphdef, state, tx = build(args.num_steps)
    step_fn = sharding.make_sharded_train_step(graphdef=graphdef, tx=tx,
                                               loss_fn=tiny_training.loss_fn, mesh=mesh)
    rows = args.global_batch // jax.process_count()
    start = jax.process_index() * rows

    def batch_fn(step):
        local = {k: v[start:start + rows] for k, v in global_batch(step, args.global_batch).items()}
        return sharding.shard_batch(local, mesh)

    checkpointer = Checkpointer(args.workdir, STAGE, keep=2)
    state = run_loop(stage=STAGE, state=sharding.replicate_state(state, mesh),
                     train_step=step_fn, batch_fn=batch_fn,
                     loop=LoopConfig(num_steps=args.num_steps, log_every=1,
                                     checkpoint_every=10**9, progress=False),
                     checkpointer=checkpointer, writer=sharding.make_writer(args.workdir),
                     meta={"processes": jax.process_count(), "devices": jax.device_count()})
    checkpointer.close()
    if sharding.is_primary():
        leaves = jax.tree.leaves((state.params, state.rest, state.opt_state))
        np.savez(args.workdir / "final.npz", *[np.asarray(x) for x in leaves])
    print(f"process {jax.process_index()}/{jax.process_count()}: {jax.device_count()} devices, "
          f"per-device batch {sharding.per_device_batch(args.global_batch, mesh)}, done",
          flush=True)


if __name__ == "__main__":
    main()
