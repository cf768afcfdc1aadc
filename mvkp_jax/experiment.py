"""A workdir's trained model: the experiment config mapped onto a model, and its checkpoint
restored into it. The one restore path of ``PoseEstimator`` (method and baseline) and
evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import nnx

from mvkp_jax import model_config
from mvkp_jax import workdir as wd
from mvkp_jax.errors import CheckpointError
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.models.pose_model import CorrespondencePoseModel, ViewpointBaseline
from mvkp_jax.train.checkpoint import Checkpointer

# The stage whose checkpoint holds the finished model of each ``config.method``.
STAGE_OF_METHOD = {"method": "pose", "baseline": "baseline"}


def model_stage(config: ml_collections.ConfigDict, workdir: str | Path = "") -> str:
    """The stage of ``config.method``'s finished model ("pose" or "baseline")."""
    method = str(config.get("method", "method"))
    if method not in STAGE_OF_METHOD:
        raise ValueError(f"{wd.config_path(workdir)}: unknown method {method!r}; valid: "
                         f"{tuple(STAGE_OF_METHOD)}")
    return STAGE_OF_METHOD[method]


def build_model(config: ml_collections.ConfigDict, stage: str, *, rngs: nnx.Rngs
                ) -> nnx.Module:
    """The model a stage trains: the encoder (descriptor), the method (pose), the baseline."""
    if stage == "descriptor":
        return DescriptorEncoder(model_config.encoder_config(config), rngs=rngs)
    if stage == "pose":
        return CorrespondencePoseModel(model_config.pose_model_config(config), rngs=rngs)
    if stage == "baseline":
        return ViewpointBaseline(model_config.baseline_config(config), rngs=rngs)
    raise ValueError(f"unknown stage {stage!r}; valid: ('descriptor', 'pose', 'baseline')")


def restore_model(workdir: str | Path, stage: str | None = None, best: bool = True
                  ) -> tuple[ml_collections.ConfigDict, nnx.Module, dict[str, Any]]:
    """The trained model of ``stage`` in a workdir (default: the finished model of its
    ``config.method``), in eval mode.

    Only the parameters and batch statistics are read (``model_restore_target``), not the
    optimiser state.

    Returns:
      (config, model, checkpoint): checkpoint is {"stage", "step", "best"} of what was
      restored (the best by the validation metric if ``best`` and one restores, else the
      latest: ``Checkpointer.restore_best_or_last``).
    Raises:
      FileNotFoundError: no ``config.json``.
      CheckpointError: no checkpoint of the stage, or one that does not restore.
    """
    workdir = Path(workdir)
    config = wd.load_config(workdir)
    stage = stage or model_stage(config, workdir)
    checkpointer = Checkpointer(workdir, stage)
    has_last = checkpointer.directory.exists() and checkpointer.latest_step() is not None
    if not has_last and not checkpointer.best_directory.exists():
        what = "pose" if stage in STAGE_OF_METHOD.values() else stage
        raise CheckpointError(
            f"{workdir} holds no trained {what} model: no checkpoint under "
            f"checkpoints/{stage} (config.method={config.get('method', 'method')!r}); train "
            "it with python -m experiments.train")
    # Shapes only: the restore overwrites every value, so nothing is initialised (or compiled).
    model = nnx.eval_shape(lambda: build_model(config, stage, rngs=nnx.Rngs(0)))
    graphdef, params, rest = nnx.split(model, nnx.Param, ...)
    target = model_restore_target(params, rest)
    if best:  # an unusable best falls back to the last checkpoint, with a warning
        state, meta, use_best = checkpointer.restore_best_or_last(target, partial=True)
    else:
        (state, meta), use_best = checkpointer.restore(target, partial=True), False
    model = nnx.merge(graphdef, state["params"], state.get("rest", rest))
    model.eval()
    step = meta.get("step", state["step"])
    return config, model, {"stage": stage, "step": int(step), "best": bool(use_best)}


def model_restore_target(params: nnx.State, rest: nnx.State) -> dict[str, Any]:
    """The part of a saved ``TrainState`` a trained model needs: {"params", "rest" (batch
    statistics; left out when the model has none), "step"} as ShapeDtypeStructs on this
    process's first device. The optimiser state and PRNG key are not read, so a checkpoint
    of any optimiser (or none) restores."""
    device = jax.sharding.make_single_device_sharding(jax.local_devices()[0])

    def placed(leaf):
        return jax.ShapeDtypeStruct(leaf.shape, leaf.dtype, sharding=device)

    target = {"params": jax.tree.map(placed, params),
              "step": jax.ShapeDtypeStruct((), jnp.int32, sharding=device)}
    if jax.tree.leaves(rest):
        target["rest"] = jax.tree.map(placed, rest)
    return target
