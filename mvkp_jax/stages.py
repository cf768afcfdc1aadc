"""The training stages as specs, and the one runner of a spec.

A ``StageSpec`` says what a stage trains and how: its model factory, loss, batch and eval
functions, the metric its best checkpoint is kept by and the config section of its
schedule. ``run_stage`` builds the train state (``train.experiment_state``), runs the
checkpointed ``train.loop.run_loop`` and returns the final (graphdef, state):

* ``descriptor_stage``: stage 1, the ``DescriptorEncoder`` on image / template-render pairs;
* ``pose_stage``: stage 2, the ``CorrespondencePoseModel`` on top of the stage-1 encoder;
* ``baseline_stage``: direct viewpoint classification with the method's total step budget.

Every stage resumes from its own checkpoints (``checkpoints/<name>``); ``batch_fn(step)`` is
a pure function of the step, so a resumed run sees the batches an uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging
from flax import nnx

from mvkp_jax import losses, scoring
from mvkp_jax.config_schema import legacy_value
from mvkp_jax.data.batch import make_pair_batch
from mvkp_jax.data.sampling import Dataset, indices_for_step
from mvkp_jax.data.sources import ExperimentData
from mvkp_jax.errors import ConfigError
from mvkp_jax.losses.pose import PoseLossFn
from mvkp_jax.model_config import (
    baseline_config,
    edge_classification_weight,
    encoder_config,
    finetune_encoder_from,
    pose_bins,
    pose_model_config,
    uses_test_time_flip,
)
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.models.pose_model import CorrespondencePoseModel, ViewpointBaseline
from mvkp_jax.test_time_flip import mirror_logits_permutations, with_test_time_flip
from mvkp_jax.train import descriptor as stage1
from mvkp_jax.train import feature_cache, sharding
from mvkp_jax.train import pose as stage2
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.experiment_state import stage_steps, stage_train_state
from mvkp_jax.train.loop import LoopConfig, run_loop
from mvkp_jax.train.state import StepLossFn, TrainState
from mvkp_jax.train.warp import WARP_DEFAULTS, check_warp
from mvkp_jax.train.writer import MetricWriter

EVAL_BATCH = 32

BatchFn = Callable[[int], dict[str, Any]]
EvalFn = Callable[[TrainState], Mapping[str, Any]]


@dataclasses.dataclass(frozen=True)
class StageRun:
    """What a stage's batch and eval functions are built from (by ``run_stage``).

    Attributes:
      config, workdir, data: the experiment.
      dist: the run's process / device layout.
      model: the stage's freshly built model; graphdef, state: its split and initial train
        state (before any resume).
    """

    config: ml_collections.ConfigDict
    workdir: Path
    data: ExperimentData
    dist: sharding.Distributed
    model: nnx.Module
    graphdef: nnx.GraphDef
    state: TrainState


@dataclasses.dataclass(frozen=True)
class StageSpec:
    """One training stage.

    Attributes:
      name: "descriptor", "pose" or "baseline": its checkpoints, metrics rows, optimiser
        (``train.experiment_state``) and step budget.
      section: the config section of its ``eval_every`` ("descriptor" or "pose").
      model: builds the initialised model to train.
      loss_fn: the train step's loss (``train.state.StepLossFn``).
      batch_fn: a ``StageRun`` -> (step -> that step's batch, this process's rows).
      eval_fn: a ``StageRun`` -> (train state -> validation metrics).
      best_metric: the eval metric the best checkpoint is kept by (None: no best).
      replicated_keys: batch entries every device holds whole (``Distributed.train_step``).
    """

    name: str
    section: str
    model: Callable[[], nnx.Module]
    loss_fn: StepLossFn
    batch_fn: Callable[[StageRun], BatchFn]
    eval_fn: Callable[[StageRun], EvalFn]
    best_metric: str | None = None
    replicated_keys: tuple[str, ...] = ()


def _loop(config: ml_collections.ConfigDict, spec: StageSpec) -> LoopConfig:
    return LoopConfig(num_steps=stage_steps(config, spec.name),
                      log_every=int(config.log_every),
                      eval_every=int(config[spec.section].eval_every),
                      checkpoint_every=int(config.checkpoint.every),
                      best_metric=spec.best_metric, progress=bool(config.progress))


def run_stage(spec: StageSpec, config: ml_collections.ConfigDict, workdir: Path,
              data: ExperimentData, writer: MetricWriter) -> tuple[nnx.GraphDef, TrainState]:
    """Train (or resume, or restore when finished) ``spec``'s stage; its (graphdef, state)."""
    model = spec.model()
    graphdef, state, tx = stage_train_state(config, model, spec.name)
    dist = sharding.Distributed()
    train_step = dist.train_step(graphdef=graphdef, tx=tx, loss_fn=spec.loss_fn,
                                 replicated_keys=spec.replicated_keys)
    run = StageRun(config=config, workdir=workdir, data=data, dist=dist, model=model,
                   graphdef=graphdef, state=state)
    batch_fn, eval_fn = spec.batch_fn(run), spec.eval_fn(run)
    checkpointer = Checkpointer(workdir, spec.name, keep=int(config.checkpoint.keep))
    try:
        state = run_loop(stage=spec.name, state=dist.state(state), train_step=train_step,
                         batch_fn=batch_fn, loop=_loop(config, spec),
                         checkpointer=checkpointer, writer=writer, eval_fn=eval_fn,
                         meta={"config": config.to_dict()})
    finally:
        checkpointer.close()
    return graphdef, state


# ----------------------------------------------------------------------------- shared parts


def _augment(config: ml_collections.ConfigDict) -> dict[str, Any]:
    a = config.data.augment
    return {"color_prob": float(a.color_prob), "color_range": tuple(a.color_range),
            "resize_prob": float(a.resize_prob),
            "resize_fractions": tuple(a.resize_fractions)}


def _warp(config: ml_collections.ConfigDict) -> dict[str, float]:
    """``descriptor.warp`` as ``train.warp.random_warp``'s kwargs (prob 0 in older configs),
    checked here so that a bad value stops the run before stage 1 compiles."""
    kwargs = {name: float(legacy_value(config, f"descriptor.warp.{name}"))
              for name in WARP_DEFAULTS}
    try:
        check_warp(**kwargs)
    except ValueError as err:
        raise ConfigError(str(err)) from err
    return kwargs


def _flip_prob(config: ml_collections.ConfigDict) -> float:
    """``data.augment.flip_prob`` (0 in configs from before it), for stage 2 and the
    baseline; the pose bins must be mirror-symmetric, as for the test-time flip."""
    prob = float(legacy_value(config, "data.augment.flip_prob"))
    if prob > 0:
        try:
            mirror_logits_permutations(pose_bins(config))
        except ValueError as err:
            raise ConfigError(f"data.augment.flip_prob > 0: {err}") from err
    return prob


def _pose_batch(images: Dataset, dist: sharding.Distributed, config: ml_collections.ConfigDict,
                step: int) -> dict[str, np.ndarray]:
    """Images and angles of the pose-labelled batch of ``step`` (this process's rows)."""
    bs, seed = int(config.pose.batch_size), int(config.seed)
    batch = images.batch(dist.local_rows(indices_for_step(len(images), step, bs, seed=seed)))
    return {"image": batch["image"], "angles": batch["angles"]}


def _rng(config: ml_collections.ConfigDict, stage: str, step: int) -> np.random.Generator:
    return np.random.default_rng([int(config.seed), zlib.crc32(stage.encode()), int(step)])


def _val_metrics(logits_fn: Callable[[jax.Array], dict[str, jax.Array]], data: ExperimentData,
                 config: ml_collections.ConfigDict) -> dict[str, Any]:
    """``viewpoint_metrics`` of ``logits_fn`` (images -> logits) on the validation split,
    with the test-time flip where the config asks for it (as ``PoseEstimator`` predicts)."""
    bins, decode = pose_bins(config), str(config.pose.decode)
    if uses_test_time_flip(config):
        logits_fn = with_test_time_flip(logits_fn, bins)

    def predict(images):
        angles, confidence = scoring.predict_angles(logits_fn, images, bins,
                                                    batch_size=EVAL_BATCH, method=decode)
        return {"angles": angles, "confidence": confidence}

    return scoring.evaluate(predict, data.val_arrays())[1]


def _pose_loss(config: ml_collections.ConfigDict) -> PoseLossFn:
    return losses.config_pose_loss(config.pose.loss, config.pose.loss_weights)


def _pose_images(run: StageRun) -> Dataset:
    return run.data.pose_images(int(run.config.data.get("num_pose_labels", 0)))


@functools.partial(jax.jit, static_argnums=0)
def _logits(graphdef: nnx.GraphDef, params, rest, images: jax.Array,
            *template_desc: jax.Array) -> dict[str, jax.Array]:
    """The model's logits (B, bins) of images (B, H, W, 3) (and (m, N, d) descriptors)."""
    return nnx.merge(graphdef, params, rest)(images, *template_desc)


# ----------------------------------------------------------------------------- stage 1


def descriptor_stage(config: ml_collections.ConfigDict) -> StageSpec:
    """Stage 1: the ``DescriptorEncoder`` (optionally from GoogLeNet weights) on pairs of
    training images and template renders; evaluated by nearest-neighbour PCK."""

    def model() -> DescriptorEncoder:
        encoder = DescriptorEncoder(encoder_config(config), rngs=nnx.Rngs(int(config.seed)))
        if config.model.encoder.pretrained:
            from mvkp_jax.models.googlenet_weights import load_torchvision_googlenet
            report = load_torchvision_googlenet(config.model.encoder.pretrained, encoder)
            logging.info("pretrained GoogLeNet weights: %s", report)
        return encoder

    contrastive = losses.get_loss(config.descriptor.loss,
                                  **losses.loss_kwargs_from_config(config.descriptor))
    loss_fn = stage1.make_descriptor_loss_fn(contrastive, stride=DescriptorEncoder.stride,
                                             augment=_augment(config), warp=_warp(config),
                                             edge_weight=edge_classification_weight(config))
    return StageSpec(name="descriptor", section="descriptor", model=model, loss_fn=loss_fn,
                     batch_fn=_descriptor_batches, eval_fn=_descriptor_eval)


def _descriptor_batches(run: StageRun) -> BatchFn:
    config, dist = run.config, run.dist
    bs = int(config.descriptor.batch_size)
    supervision = str(config.descriptor.supervision)
    pool = run.data.template_pool
    train_images = run.data.descriptor_images()
    max_gap = float(config.descriptor.get("pair_max_azimuth_gap", 180.0))

    def batch_fn(step):
        idx = dist.local_rows(indices_for_step(len(train_images), step, bs,
                                               seed=int(config.seed)))
        images = train_images.batch(idx)
        if max_gap >= 180.0:  # the paper's uniform draw (kept bit-identical to before)
            t_idx = dist.local_rows(_rng(config, "descriptor", step).integers(
                0, len(pool["image"]), bs))
        else:  # each process draws for its own rows
            rng = np.random.default_rng([int(config.seed), step, jax.process_index()])
            t_idx = stage1.pick_templates(images["angles"][:, 0], pool["angles"][:, 0],
                                          max_gap, rng)
        templates = {k: v[t_idx] for k, v in pool.items()}
        return make_pair_batch(images, templates, supervision)

    return batch_fn


def _descriptor_eval(run: StageRun) -> EvalFn:
    config, graphdef = run.config, run.graphdef
    eval_pairs = run.data.descriptor_eval_pairs(seed=int(config.seed))

    @jax.jit
    def nn_errors(params, rest, pairs):
        enc = nnx.merge(graphdef, params, rest)
        d1, d2 = enc(pairs["image1"]), enc(pairs["image2"])
        return scoring.nearest_neighbour_errors(d1, d2, pairs["points1"], pairs["points2"],
                                               stride=DescriptorEncoder.stride)

    def eval_fn(st):
        errors = np.asarray(nn_errors(st.params, st.rest, eval_pairs))
        return scoring.pck(errors, eval_pairs["valid"], tuple(config.descriptor.pck_thresholds))

    return eval_fn


# ----------------------------------------------------------------------------- stage 2


def _template_arrays(data: ExperimentData) -> tuple[jax.Array, jax.Array]:
    views = data.template_views
    return jnp.asarray(views["image"]), jnp.asarray(views["keypoints"])


@functools.partial(jax.jit, static_argnums=0)
def _template_descriptors(graphdef: nnx.GraphDef, params, rest, images: jax.Array,
                          keypoints: jax.Array) -> jax.Array:
    """(m, N, d) keypoint descriptors of the (m, H, W, 3) template views."""
    return nnx.merge(graphdef, params, rest).template_descriptors(images, keypoints)


def _frozen_template_desc(run: StageRun) -> jax.Array | None:
    """The template descriptors of the frozen stage-1 encoder (None when any of it trains)."""
    if bool(run.config.pose.finetune_encoder) or finetune_encoder_from(run.config):
        return None
    return _template_descriptors(run.graphdef, run.state.params, run.state.rest,
                                 *_template_arrays(run.data))


def _encoder_parts(run: StageRun) -> tuple[nnx.GraphDef, tuple]:
    """(graphdef, (params, rest)) of the pose model's encoder at the start of stage 2."""
    graphdef, _, _ = nnx.split(run.model.encoder, nnx.Param, ...)
    return graphdef, (run.state.params["encoder"], run.state.rest["encoder"])


def _frozen_template_inputs(run: StageRun, layer: str) -> jax.Array:
    """(m, h, w, c): the template views' inputs of encoder ``layer`` (the frozen part's)."""
    graphdef, encoder_state = _encoder_parts(run)
    images, _ = _template_arrays(run.data)
    return jax.jit(lambda x: nnx.merge(graphdef, *encoder_state).layer_input(x, layer))(images)


def _cached_features(run: StageRun, template_desc: jax.Array, pose_images: Dataset
                     ) -> feature_cache.CachedPoseFeatures:
    """The frozen encoder's maps of every pose image (``train.feature_cache``), from the
    workdir's cache when one was built from the same inputs."""
    config = run.config
    graphdef, encoder_state = _encoder_parts(run)
    layer = finetune_encoder_from(config)
    digest, arrays = feature_cache.dataset_digest(pose_images)
    copies, dtype = int(config.pose.feature_cache_copies), str(config.pose.feature_cache_dtype)
    augment = _augment(config) if copies > 1 else None
    flip_prob = _flip_prob(config) if copies > 1 else 0.0
    key = feature_cache.cache_key(encoder_state=encoder_state, template_desc=template_desc,
                                  data_digest=digest, image_size=int(config.data.image_size),
                                  copies=copies, augment=augment, seed=int(config.seed),
                                  dtype=dtype, flip_prob=flip_prob, layer=layer)
    if layer:  # the frozen layers' output, the trained layers' input
        encode = jax.jit(lambda x: nnx.merge(graphdef, *encoder_state).layer_input(x, layer))
    else:
        encode = jax.jit(lambda x: nnx.merge(graphdef, *encoder_state)(x))

    def build():
        logging.info("stage 2: encoding %d images x %d copies for the frozen-encoder cache",
                     len(arrays["image"]), copies)
        flips = (feature_cache.draw_flips(copies, len(arrays["angles"]), prob=flip_prob,
                                          seed=int(config.seed)) if flip_prob > 0 else None)
        features = feature_cache.encode_copies(encode, arrays["image"], copies=copies,
                                               augment=augment, seed=int(config.seed),
                                               dtype=dtype, flips=flips)
        angles = (arrays["angles"] if flips is None
                  else feature_cache.copy_angles(arrays["angles"], flips))
        return {"features": features, "angles": angles}

    cache, built = feature_cache.load_or_build(run.workdir, key, build)
    if not built:
        logging.info("stage 2: frozen-encoder features read from the cache (key %s)", key)
    return feature_cache.CachedPoseFeatures(cache["features"], cache["angles"],
                                            batch_size=int(config.pose.batch_size),
                                            seed=int(config.seed),
                                            name="query_inputs" if layer else "query_desc")


def _uses_feature_cache(config: ml_collections.ConfigDict) -> bool:
    return not bool(config.pose.finetune_encoder) and bool(config.pose.feature_cache)


def pose_stage(config: ml_collections.ConfigDict, encoder_state: TrainState) -> StageSpec:
    """Stage 2: the ``CorrespondencePoseModel`` whose encoder starts from ``encoder_state``
    (stage 1's), frozen (optionally on cached features) or fine-tuned; best by val MedErr."""

    def model() -> CorrespondencePoseModel:
        pose_model = CorrespondencePoseModel(pose_model_config(config),
                                             rngs=nnx.Rngs(int(config.seed) + 1))
        nnx.update(pose_model.encoder, encoder_state.params, encoder_state.rest)
        return pose_model

    finetune, layer = bool(config.pose.finetune_encoder), finetune_encoder_from(config)
    bins = pose_bins(config)
    if _uses_feature_cache(config):
        loss_fn = feature_cache.make_cached_pose_loss_fn(_pose_loss(config), bins,
                                                         finetune_from=layer)
        shared = ("template_inputs", "template_keypoints") if layer else ("template_desc",)
    else:
        loss_fn = stage2.make_pose_loss_fn(_pose_loss(config), bins, finetune_encoder=finetune,
                                           augment=_augment(config),
                                           flip_prob=_flip_prob(config), finetune_from=layer)
        shared = (("template_images", "template_keypoints") if finetune or layer
                  else ("template_desc",))
    return StageSpec(name="pose", section="pose", model=model, loss_fn=loss_fn,
                     batch_fn=_pose_batches, eval_fn=_pose_eval, best_metric="med_err",
                     replicated_keys=shared)


def _pose_batches(run: StageRun) -> BatchFn:
    config, dist = run.config, run.dist
    finetune, cached = bool(config.pose.finetune_encoder), _uses_feature_cache(config)
    layer = finetune_encoder_from(config)
    t_images, t_keypoints = _template_arrays(run.data)
    frozen_desc = _frozen_template_desc(run)
    t_inputs = _frozen_template_inputs(run, layer) if cached and layer else None
    pose_images = _pose_images(run)
    features: list[feature_cache.CachedPoseFeatures] = []  # built at the first step run

    def batch_fn(step):
        if cached:
            if not features:
                features.append(_cached_features(run, frozen_desc, pose_images))
            out = features[0].batch(step, dist.local_rows)
            if layer:
                out.update(template_inputs=t_inputs, template_keypoints=t_keypoints)
            else:
                out["template_desc"] = frozen_desc
            return out
        out = _pose_batch(pose_images, dist, config, step)
        if finetune or layer:
            out.update(template_images=t_images, template_keypoints=t_keypoints)
        else:
            out["template_desc"] = frozen_desc
        return out

    return batch_fn


def _pose_eval(run: StageRun) -> EvalFn:
    graphdef = run.graphdef
    t_images, t_keypoints = _template_arrays(run.data)

    def eval_fn(st):
        desc = _template_descriptors(graphdef, st.params, st.rest, t_images, t_keypoints)
        return _val_metrics(lambda x: _logits(graphdef, st.params, st.rest, x, desc),
                            run.data, run.config)

    return eval_fn


# ----------------------------------------------------------------------------- baseline


def baseline_stage(config: ml_collections.ConfigDict) -> StageSpec:
    """The baseline: ``ViewpointBaseline`` trained end to end on the pose labels for both
    stages' steps; best by val MedErr."""

    def model() -> ViewpointBaseline:
        return ViewpointBaseline(baseline_config(config), rngs=nnx.Rngs(int(config.seed)))

    loss_fn = stage2.make_baseline_loss_fn(_pose_loss(config), pose_bins(config),
                                           augment=_augment(config),
                                           flip_prob=_flip_prob(config))
    return StageSpec(name="baseline", section="pose", model=model, loss_fn=loss_fn,
                     batch_fn=_baseline_batches, eval_fn=_baseline_eval,
                     best_metric="med_err")


def _baseline_batches(run: StageRun) -> BatchFn:
    pose_images = _pose_images(run)
    return lambda step: _pose_batch(pose_images, run.dist, run.config, step)


def _baseline_eval(run: StageRun) -> EvalFn:
    graphdef = run.graphdef

    def eval_fn(st):
        return _val_metrics(lambda x: _logits(graphdef, st.params, st.rest, x), run.data,
                            run.config)

    return eval_fn


# ----------------------------------------------------------------------------- by name


def train_descriptor_stage(config: ml_collections.ConfigDict, workdir: Path,
                           data: ExperimentData, writer: MetricWriter
                           ) -> tuple[nnx.GraphDef, TrainState]:
    """Stage 1. Returns (graphdef, state) of the trained ``DescriptorEncoder``."""
    return run_stage(descriptor_stage(config), config, workdir, data, writer)


def train_pose_stage(config: ml_collections.ConfigDict, workdir: Path, data: ExperimentData,
                     writer: MetricWriter, encoder_graphdef: nnx.GraphDef,
                     encoder_state: TrainState) -> tuple[nnx.GraphDef, TrainState]:
    """Stage 2 on top of the stage-1 encoder. Returns (graphdef, state).

    ``encoder_graphdef`` is unused (the pose model builds its own encoder); it stays for
    callers of the two-stage signature."""
    del encoder_graphdef
    return run_stage(pose_stage(config, encoder_state), config, workdir, data, writer)


def train_baseline_stage(config: ml_collections.ConfigDict, workdir: Path,
                         data: ExperimentData, writer: MetricWriter
                         ) -> tuple[nnx.GraphDef, TrainState]:
    """Direct viewpoint classification with the method's total step budget."""
    return run_stage(baseline_stage(config), config, workdir, data, writer)
