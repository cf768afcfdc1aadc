"""Data-parallel and multi-host training with ``jax.sharding`` (no hand-written collectives).

One mesh axis, ``"data"``, spans every device of every process. The train state is replicated
and the batch is split on its leading axis; ``make_sharded_train_step`` jits the project's own
step (``state.make_train_step``) with those shardings, so XLA inserts the gradient all-reduce
(and the global BatchNorm statistics) itself. Results equal a single-device run of the same
global batch up to float summation order.

Multi-host: call ``initialize_distributed`` first (``mvkp_jax.distributed`` does, from
its flags); every process then builds the same mesh,
feeds ITS rows of the global batch to ``shard_batch``, and calls the step and the checkpointer
(Orbax coordinates a multi-host save); only process 0 writes metrics (``make_writer``).

    >>> mesh = make_data_mesh()
    >>> step = make_sharded_train_step(graphdef=g, tx=tx, loss_fn=loss_fn, mesh=mesh)
    >>> state = replicate_state(state, mesh)
    >>> state, metrics = step(state, shard_batch(batch, mesh))
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np
import optax
from absl import logging
from flax import nnx
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mvkp_jax.train.state import StepLossFn, TrainState, make_train_step
from mvkp_jax.train.writer import MetricWriter, NullWriter

DATA_AXIS = "data"


def make_data_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh with axis ``"data"`` over ``devices`` (default: all devices of all processes).

    The axis is ``Auto`` (not JAX's default ``Explicit``) so that any injected loss function
    works unchanged: the compiler propagates shardings instead of requiring every op to have a
    sharding-typed rule.
    """
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("make_data_mesh needs at least one device")
    return jax.make_mesh((len(devices),), (DATA_AXIS,), axis_types=(AxisType.Auto,),
                         devices=devices)


def data_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over the ``"data"`` axis; other axes whole."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of ``mesh``."""
    return NamedSharding(mesh, P())


def per_device_batch(global_batch: int, mesh: Mesh) -> int:
    """Examples per device for a global batch of ``global_batch`` rows.

    Raises:
      ValueError: ``global_batch`` is not a positive multiple of the number of devices.
    """
    n = mesh.devices.size
    if global_batch <= 0 or global_batch % n:
        raise ValueError(f"global batch size {global_batch} must be a positive multiple of the "
                         f"{n} devices of the data mesh")
    return global_batch // n


def _local_device_count(mesh: Mesh) -> int:
    return sum(d.process_index == jax.process_index() for d in mesh.devices.flat)


def shard_batch(batch: Mapping[str, Any], mesh: Mesh, *,
                replicated_keys: Sequence[str] = ()) -> dict[str, jax.Array]:
    """Host arrays -> global ``jax.Array``s split on the leading axis.

    Args:
      batch: ``{key: (B, ...)}``. With one process B is the global batch; with several, each
        process passes ITS rows (B = global batch / process count, its slice of the data).
      mesh: from ``make_data_mesh``.
      replicated_keys: keys shared by every example (e.g. template descriptors ``(m, N, d)``),
        copied whole to every device instead of split; identical on every process.
    Returns:
      ``{key: jax.Array}`` of global shape ``(B * process_count, ...)`` (replicated keys keep
      their shape).
    Raises:
      ValueError: naming the key whose leading axis does not split over the devices.
    """
    n_local = _local_device_count(mesh)
    if n_local == 0:
        raise ValueError(f"process {jax.process_index()} has no device in the mesh")
    scale = mesh.devices.size // n_local
    out = {}
    for key, value in batch.items():
        x = np.asarray(value)
        if key in replicated_keys:
            out[key] = jax.make_array_from_process_local_data(replicated(mesh), x, x.shape)
            continue
        if x.ndim == 0 or x.shape[0] % n_local:
            rows = "a scalar" if x.ndim == 0 else f"{x.shape[0]} rows"
            where = ("" if scale == 1
                     else f" on process {jax.process_index()} (per-process rows)")
            raise ValueError(
                f"batch[{key!r}] has {rows}{where}, which does not split over the "
                f"{n_local} local devices of the data mesh ({mesh.devices.size} in all); use a "
                "batch size that is a multiple of the device count, or pass the key in "
                "replicated_keys if it is shared by all examples")
        global_shape = (x.shape[0] * scale,) + x.shape[1:]
        out[key] = jax.make_array_from_process_local_data(data_sharding(mesh), x, global_shape)
    return out


def replicate_state(state: Any, mesh: Mesh) -> Any:
    """Every leaf of ``state`` (params, BatchNorm statistics, optimiser state) on all devices.

    In multi-host runs every process must hold the same values (same seed), as after
    ``create_train_state`` with the same key.
    """
    return jax.device_put(state, replicated(mesh))


def make_sharded_train_step(*, graphdef: nnx.GraphDef, tx: optax.GradientTransformation,
                            loss_fn: StepLossFn, mesh: Mesh, replicated_keys: Sequence[str] = (),
                            donate: bool = True
                            ) -> Callable[[TrainState, Mapping[str, Any]], tuple[TrainState, dict]]:
    """``state.make_train_step`` jitted for the data mesh: ``(state, batch) -> (state, metrics)``.

    The state comes in and goes out replicated, batch keys are split on the leading axis
    (``replicated_keys`` are not), metrics are replicated scalars. The step itself is the
    project's, composed here, so its loss, metrics and RNG handling are identical; the batch
    size and learning rate are the config's (the global batch).

    ``batch`` may be ``shard_batch`` output or host arrays, which go through ``shard_batch``
    (with several processes: this process's rows).
    """
    step = make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn, donate=False)
    rep, split = replicated(mesh), data_sharding(mesh)
    replicated_keys = frozenset(replicated_keys)

    def call(state, split_part, rep_part):
        return step(state, {**split_part, **rep_part})

    jitted = jax.jit(call, in_shardings=(rep, split, rep), out_shardings=(rep, rep),
                     donate_argnums=(0,) if donate else ())

    def sharded_step(state: TrainState, batch: Mapping[str, Any]) -> tuple[TrainState, dict]:
        host = {k: v for k, v in batch.items() if not isinstance(v, jax.Array)}
        batch = {**batch, **shard_batch(host, mesh, replicated_keys=tuple(replicated_keys))}
        return jitted(state, {k: v for k, v in batch.items() if k not in replicated_keys},
                      {k: v for k, v in batch.items() if k in replicated_keys})

    sharded_step.jitted = jitted  # for compile-count checks (``_cache_size``)
    return sharded_step


# ----------------------------------------------------------------------------- multi-host


def initialize_distributed(coordinator_address: str | None = None,
                           num_processes: int | None = None,
                           process_id: int | None = None, **kwargs) -> None:
    """``jax.distributed.initialize`` (all None: auto-detect the cluster); before any JAX op.

    Raises:
      ValueError: an incomplete explicit setup (a coordinator without the process count/id).
    """
    given = [v is not None for v in (coordinator_address, num_processes, process_id)]
    if any(given) and not all(given) and not _cluster_env():
        raise ValueError("outside a detected cluster, --coordinator_address, --num_processes "
                         "and --process_id must all be given; got "
                         f"{coordinator_address=}, {num_processes=}, {process_id=}")
    jax.distributed.initialize(coordinator_address=coordinator_address,
                               num_processes=num_processes, process_id=process_id, **kwargs)
    logging.info("process %d of %d: %d local / %d global devices", jax.process_index(),
                 jax.process_count(), jax.local_device_count(), jax.device_count())


def _cluster_env() -> bool:
    return any(k in os.environ for k in ("SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE",
                                         "TPU_WORKER_HOSTNAMES", "JOBSET_NAME"))


def is_primary() -> bool:
    """Process 0: the one that writes logs, reports and plots."""
    return jax.process_index() == 0


def make_writer(workdir: str | os.PathLike, **kwargs) -> MetricWriter:
    """``MetricWriter(workdir, **kwargs)`` on process 0, a ``NullWriter`` elsewhere."""
    return MetricWriter(workdir, **kwargs) if is_primary() else NullWriter()


class Distributed:
    """One device: the plain jitted step. Several (or several processes): the same step
    data-parallel over a ``data`` mesh, each process loading only its rows of each batch."""

    def __init__(self):
        self.mesh = make_data_mesh() if jax.device_count() > 1 else None

    def train_step(self, *, graphdef: nnx.GraphDef, tx: optax.GradientTransformation,
                   loss_fn: StepLossFn, replicated_keys: Sequence[str] = ()
                   ) -> Callable[[TrainState, Mapping[str, Any]], tuple[TrainState, dict]]:
        if self.mesh is None:
            return make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn)
        return make_sharded_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn,
                                       mesh=self.mesh, replicated_keys=replicated_keys)

    def state(self, state: TrainState) -> TrainState:
        return state if self.mesh is None else replicate_state(state, self.mesh)

    def local_rows(self, indices: np.ndarray) -> np.ndarray:
        """This process's share of a global batch's item indices."""
        if jax.process_count() == 1:
            return indices
        return np.array_split(indices, jax.process_count())[jax.process_index()]
