"""Per-stage optimisers and train states built from an experiment config."""

from __future__ import annotations

import jax
import ml_collections
import optax
from flax import nnx

from mvkp_jax.model_config import finetune_encoder_from
from mvkp_jax.models.encoder import ENCODER_LAYERS
from mvkp_jax.train.optim import make_optimizer
from mvkp_jax.train.state import TrainState, create_train_state, with_frozen

STAGES = ("descriptor", "pose", "baseline")


def stage_steps(config: ml_collections.ConfigDict, stage: str) -> int:
    """Number of optimiser steps of ``stage``. The baseline gets both stages' budget."""
    if stage == "descriptor":
        return int(config.descriptor.steps)
    if stage == "pose":
        return int(config.pose.steps)
    if stage == "baseline":
        return int(config.descriptor.steps) + int(config.pose.steps)
    raise ValueError(f"unknown stage {stage!r}; valid: {STAGES}")


def make_stage_optimizer(config: ml_collections.ConfigDict, stage: str, params
                         ) -> optax.GradientTransformation:
    """The optimiser of ``stage``; in stage 2 a frozen encoder gets no updates at all."""
    section = config.descriptor if stage == "descriptor" else config.pose
    tx = make_optimizer(section.optimizer, float(section.learning_rate),
                        steps=stage_steps(config, stage), schedule=section.schedule,
                        schedule_kwargs=section.get("schedule_kwargs", None) or {},
                        weight_decay=float(section.weight_decay))
    if stage == "pose":
        tx = with_frozen(tx, params, frozen_encoder_prefixes(config))
    return tx


def frozen_encoder_prefixes(config: ml_collections.ConfigDict) -> tuple[str, ...]:
    """The parameter paths stage 2 never updates: the whole encoder when it is frozen, the
    layers below ``pose.finetune_encoder_from`` when that is set, none when fine-tuned."""
    if config.pose.finetune_encoder:
        return ()
    start = finetune_encoder_from(config)
    if not start:
        return ("encoder",)
    return tuple(f"encoder.{name}" for name in ENCODER_LAYERS[:ENCODER_LAYERS.index(start)])


def stage_train_state(config: ml_collections.ConfigDict, model: nnx.Module, stage: str
                      ) -> tuple[nnx.GraphDef, TrainState, optax.GradientTransformation]:
    """(graphdef, initial state, optimiser) of ``model`` for ``stage``."""
    _, params, _ = nnx.split(model, nnx.Param, ...)
    tx = make_stage_optimizer(config, stage, params)
    key = jax.random.fold_in(jax.random.key(int(config.seed)), STAGES.index(stage))
    graphdef, state = create_train_state(model, tx, key)
    return graphdef, state, tx


def abstract_train_state(config: ml_collections.ConfigDict, model: nnx.Module, stage: str
                         ) -> TrainState:
    """Shapes and dtypes of ``stage``'s train state (a restore target)."""
    return jax.eval_shape(lambda: stage_train_state(config, model, stage)[1])
