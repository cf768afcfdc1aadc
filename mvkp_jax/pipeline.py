"""The main job: data, stage 1 (descriptors), stage 2 (pose) or the baseline, evaluation.

``train_and_evaluate(config, workdir)`` is what ``python -m experiments.train`` runs. Every
stage resumes from its own checkpoints, so re-running an interrupted command continues it; a
finished stage is skipped (its final checkpoint is restored).
"""

from __future__ import annotations

import contextlib
import zlib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging
from flax import nnx

from mvkp_jax import losses, scoring
from mvkp_jax.data.batch import SUPERVISIONS, make_pair_batch  # noqa: F401 - SUPERVISIONS: CLI
from mvkp_jax.data.sampling import Dataset, indices_for_step
from mvkp_jax.data.sources import ExperimentData, prepare_data
from mvkp_jax.errors import ConfigError
from mvkp_jax.model_config import (
    baseline_config,
    encoder_config,
    pose_bins,
    pose_model_config,
)
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.models.pose_model import CorrespondencePoseModel, ViewpointBaseline
from mvkp_jax.train import descriptor as stage1
from mvkp_jax.train import feature_cache, sharding
from mvkp_jax.train import pose as stage2
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.config_checks import check_resume, validate_config
from mvkp_jax.train.experiment_state import stage_steps, stage_train_state
from mvkp_jax.train.loop import LoopConfig, run_loop
from mvkp_jax.train.state import TrainState
from mvkp_jax.train.writer import MetricWriter
from mvkp_jax.workdir import save_config
from mvkp_jax.workdir_lock import WorkdirLock

EVAL_BATCH = 32


def _augment(config) -> dict[str, Any]:
    a = config.data.augment
    return {"color_prob": float(a.color_prob), "color_range": tuple(a.color_range),
            "resize_prob": float(a.resize_prob),
            "resize_fractions": tuple(a.resize_fractions)}


def _loop(config, section, stage: str, *, best_metric: str | None) -> LoopConfig:
    return LoopConfig(num_steps=stage_steps(config, stage), log_every=int(config.log_every),
                      eval_every=int(section.eval_every),
                      checkpoint_every=int(config.checkpoint.every), best_metric=best_metric,
                      progress=bool(config.progress))


def _run_stage(stage: str, config, section, workdir: Path, writer: MetricWriter, *, state,
               train_step, batch_fn, eval_fn, best_metric: str | None,
               dist: sharding.Distributed) -> TrainState:
    """Checkpointed ``run_loop`` of one stage; returns its final train state."""
    checkpointer = Checkpointer(workdir, stage, keep=int(config.checkpoint.keep))
    try:
        return run_loop(stage=stage, state=dist.state(state), train_step=train_step,
                        batch_fn=batch_fn,
                        loop=_loop(config, section, stage, best_metric=best_metric),
                        checkpointer=checkpointer, writer=writer, eval_fn=eval_fn,
                        meta={"config": config.to_dict()})
    finally:
        checkpointer.close()


def _pose_batch(images: Dataset, dist: sharding.Distributed, config, step: int) -> dict:
    """Images and angles of the pose-labelled batch of ``step`` (this process's rows)."""
    bs, seed = int(config.pose.batch_size), int(config.seed)
    batch = images.batch(dist.local_rows(indices_for_step(len(images), step, bs, seed=seed)))
    return {"image": batch["image"], "angles": batch["angles"]}


def _rng(config, stage: str, step: int) -> np.random.Generator:
    return np.random.default_rng([int(config.seed), zlib.crc32(stage.encode()), int(step)])


# ----------------------------------------------------------------------------- stage 1


def train_descriptor_stage(config: ml_collections.ConfigDict, workdir: Path, data: ExperimentData,
                           writer: MetricWriter) -> tuple[nnx.GraphDef, TrainState]:
    """Stage 1. Returns (graphdef, state) of the trained ``DescriptorEncoder``."""
    encoder = DescriptorEncoder(encoder_config(config), rngs=nnx.Rngs(int(config.seed)))
    if config.model.encoder.pretrained:
        from mvkp_jax.models.googlenet_weights import load_torchvision_googlenet
        report = load_torchvision_googlenet(config.model.encoder.pretrained, encoder)
        logging.info("pretrained GoogLeNet weights: %s", report)
    graphdef, state, tx = stage_train_state(config, encoder, "descriptor")
    contrastive = losses.get_loss(config.descriptor.loss,
                                  **losses.loss_kwargs_from_config(config.descriptor))
    loss_fn = stage1.make_descriptor_loss_fn(contrastive, stride=DescriptorEncoder.stride,
                                             augment=_augment(config))
    dist = sharding.Distributed()
    train_step = dist.train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn)
    bs = int(config.descriptor.batch_size)
    supervision = str(config.descriptor.supervision)
    pool = data.template_pool
    train_images = data.descriptor_images()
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

    eval_pairs = data.descriptor_eval_pairs(seed=int(config.seed))

    @jax.jit
    def nn_errors(params, rest, pairs):
        enc = nnx.merge(graphdef, params, rest)
        d1, d2 = enc(pairs["image1"]), enc(pairs["image2"])
        return scoring.nearest_neighbour_errors(d1, d2, pairs["points1"], pairs["points2"],
                                               stride=DescriptorEncoder.stride)

    def eval_fn(st):
        errors = np.asarray(nn_errors(st.params, st.rest, eval_pairs))
        return scoring.pck(errors, eval_pairs["valid"], tuple(config.descriptor.pck_thresholds))

    state = _run_stage("descriptor", config, config.descriptor, workdir, writer, state=state,
                       train_step=train_step, batch_fn=batch_fn, eval_fn=eval_fn,
                       best_metric=None, dist=dist)
    return graphdef, state


# ----------------------------------------------------------------------------- stage 2


def _val_metrics(logits_fn, data: ExperimentData, config) -> dict[str, Any]:
    """``viewpoint_metrics`` of ``logits_fn`` (images -> logits) on the validation split."""
    bins, decode = pose_bins(config), str(config.pose.decode)

    def predict(images):
        angles, confidence = scoring.predict_angles(logits_fn, images, bins,
                                                    batch_size=EVAL_BATCH, method=decode)
        return {"angles": angles, "confidence": confidence}

    return scoring.evaluate(predict, data.val_arrays())[1]


def _template_arrays(data: ExperimentData) -> tuple[jax.Array, jax.Array]:
    views = data.template_views
    return jnp.asarray(views["image"]), jnp.asarray(views["keypoints"])


def _cached_features(config, workdir: Path, model, state, template_desc, pose_images
                     ) -> feature_cache.CachedPoseFeatures:
    """The frozen encoder's maps of every pose image (``train.feature_cache``), from the
    workdir's cache when one was built from the same inputs."""
    graphdef, _, _ = nnx.split(model.encoder, nnx.Param, ...)
    encoder_state = (state.params["encoder"], state.rest["encoder"])
    digest, arrays = feature_cache.dataset_digest(pose_images)
    copies, dtype = int(config.pose.feature_cache_copies), str(config.pose.feature_cache_dtype)
    augment = _augment(config) if copies > 1 else None
    key = feature_cache.cache_key(encoder_state=encoder_state, template_desc=template_desc,
                                  data_digest=digest, image_size=int(config.data.image_size),
                                  copies=copies, augment=augment, seed=int(config.seed),
                                  dtype=dtype)
    encode = jax.jit(lambda x: nnx.merge(graphdef, *encoder_state)(x))

    def build():
        logging.info("stage 2: encoding %d images x %d copies for the frozen-encoder cache",
                     len(arrays["image"]), copies)
        return {"features": feature_cache.encode_copies(
                    encode, arrays["image"], copies=copies, augment=augment,
                    seed=int(config.seed), dtype=dtype),
                "angles": arrays["angles"]}

    cache, built = feature_cache.load_or_build(workdir, key, build)
    if not built:
        logging.info("stage 2: frozen-encoder features read from the cache (key %s)", key)
    return feature_cache.CachedPoseFeatures(cache["features"], cache["angles"],
                                            batch_size=int(config.pose.batch_size),
                                            seed=int(config.seed))


def train_pose_stage(config: ml_collections.ConfigDict, workdir: Path, data: ExperimentData,
                     writer: MetricWriter, encoder_graphdef: nnx.GraphDef,
                     encoder_state: TrainState) -> tuple[nnx.GraphDef, TrainState]:
    """Stage 2 on top of the stage-1 encoder. Returns (graphdef, state)."""
    model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(int(config.seed) + 1))
    nnx.update(model.encoder, encoder_state.params, encoder_state.rest)
    finetune = bool(config.pose.finetune_encoder)
    graphdef, state, tx = stage_train_state(config, model, "pose")
    bins = pose_bins(config)
    pose_loss = losses.get_pose_loss(config.pose.loss, weights=tuple(config.pose.loss_weights))
    cached = not finetune and bool(config.pose.feature_cache)
    if cached:
        loss_fn = feature_cache.make_cached_pose_loss_fn(pose_loss, bins)
    else:
        loss_fn = stage2.make_pose_loss_fn(pose_loss, bins, finetune_encoder=finetune,
                                           augment=_augment(config))
    dist = sharding.Distributed()
    shared = ("template_images", "template_keypoints") if finetune else ("template_desc",)
    train_step = dist.train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn,
                                 replicated_keys=shared)
    t_images, t_keypoints = _template_arrays(data)
    template_fn = jax.jit(lambda p, r, i, k: nnx.merge(graphdef, p, r).template_descriptors(i, k))
    frozen_desc = None if finetune else template_fn(state.params, state.rest, t_images,
                                                    t_keypoints)
    pose_images = data.pose_images(int(config.data.get("num_pose_labels", 0)))
    features: list[feature_cache.CachedPoseFeatures] = []  # built at the first step run

    def batch_fn(step):
        if cached:
            if not features:
                features.append(_cached_features(config, workdir, model, state, frozen_desc,
                                                 pose_images))
            out = features[0].batch(step, dist.local_rows)
            out["template_desc"] = frozen_desc
            return out
        out = _pose_batch(pose_images, dist, config, step)
        if finetune:
            out.update(template_images=t_images, template_keypoints=t_keypoints)
        else:
            out["template_desc"] = frozen_desc
        return out

    @jax.jit
    def logits(params, rest, images, template_desc):
        return nnx.merge(graphdef, params, rest)(images, template_desc)

    def eval_fn(st):
        desc = template_fn(st.params, st.rest, t_images, t_keypoints)
        return _val_metrics(lambda x: logits(st.params, st.rest, x, desc), data, config)

    state = _run_stage("pose", config, config.pose, workdir, writer, state=state,
                       train_step=train_step, batch_fn=batch_fn, eval_fn=eval_fn,
                       best_metric="med_err", dist=dist)
    return graphdef, state


# ----------------------------------------------------------------------------- baseline


def train_baseline_stage(config: ml_collections.ConfigDict, workdir: Path, data: ExperimentData,
                         writer: MetricWriter) -> tuple[nnx.GraphDef, TrainState]:
    """Direct viewpoint classification with the method's total step budget."""
    model = ViewpointBaseline(baseline_config(config), rngs=nnx.Rngs(int(config.seed)))
    graphdef, state, tx = stage_train_state(config, model, "baseline")
    bins = pose_bins(config)
    pose_loss = losses.get_pose_loss(config.pose.loss, weights=tuple(config.pose.loss_weights))
    loss_fn = stage2.make_baseline_loss_fn(pose_loss, bins, augment=_augment(config))
    dist = sharding.Distributed()
    train_step = dist.train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn)
    pose_images = data.pose_images(int(config.data.get("num_pose_labels", 0)))

    def batch_fn(step):
        return _pose_batch(pose_images, dist, config, step)

    @jax.jit
    def logits(params, rest, images):
        return nnx.merge(graphdef, params, rest)(images)

    def eval_fn(st):
        return _val_metrics(lambda x: logits(st.params, st.rest, x), data, config)

    state = _run_stage("baseline", config, config.pose, workdir, writer, state=state,
                       train_step=train_step, batch_fn=batch_fn, eval_fn=eval_fn,
                       best_metric="med_err", dist=dist)
    return graphdef, state


# ----------------------------------------------------------------------------- main job


def check_workdir(workdir: Path, *, min_free_bytes: int = 200 * 2**20) -> None:
    """Fail before training when the workdir cannot be written or its disk is nearly full."""
    import shutil
    import tempfile

    try:
        workdir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=workdir):
            pass
    except OSError as err:
        raise OSError(f"workdir {workdir} is not writable ({err.strerror})") from err
    free = shutil.disk_usage(workdir).free
    if free < min_free_bytes:
        raise OSError(f"only {free / 2**20:.0f} MiB free under {workdir}; checkpoints and data "
                      f"need at least {min_free_bytes / 2**20:.0f} MiB")


def _prepare_data_once(config, workdir: Path) -> ExperimentData:
    """Process 0 generates and caches the data; the others wait, then load the caches."""
    if jax.process_count() == 1:
        return prepare_data(config, workdir)
    from jax.experimental import multihost_utils

    data = prepare_data(config, workdir) if sharding.is_primary() else None
    multihost_utils.sync_global_devices("mvkp_jax: data prepared")
    return data if data is not None else prepare_data(config, workdir)


STAGE_CHOICES = ("all", "descriptor")


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str | Path, *,
                       evaluate: bool = True, stages: str = "all") -> dict[str, Any]:
    """Run the experiment of ``config`` in ``workdir``; returns the evaluation report.

    ``stages="descriptor"`` trains (or resumes) stage 1 only and returns its descriptor
    report (``descriptor_report``); a later ``stages="all"`` run in the same workdir reuses
    that stage-1 checkpoint. In a multi-process run every process trains; only process 0
    writes the config, logs and the report (checkpoints are written jointly by Orbax).

    Before anything is written the config is validated (``config_checks``), the workdir is
    locked against a second run (``workdir_lock``) and, when it holds a config.json, the
    config must be one that may resume it (``config_checks.check_resume``).
    """
    if stages not in STAGE_CHOICES:
        raise ConfigError(f"stages must be one of {STAGE_CHOICES}; got {stages!r}")
    validate_config(config, stages=stages)
    workdir = Path(workdir).resolve()
    check_workdir(workdir)
    lock = WorkdirLock(workdir) if sharding.is_primary() else contextlib.nullcontext()
    with lock:
        check_resume(config, workdir)
        if sharding.is_primary():
            save_config(config, workdir)
        return _train_and_evaluate(config, workdir, evaluate=evaluate, stages=stages)


def _train_and_evaluate(config, workdir: Path, *, evaluate: bool, stages: str):
    writer = sharding.make_writer(workdir, tensorboard=bool(config.tensorboard))
    try:
        data = _prepare_data_once(config, workdir)
        if config.method == "baseline":
            train_baseline_stage(config, workdir, data, writer)
        else:
            graphdef, state = train_descriptor_stage(config, workdir, data, writer)
            if stages == "all":
                train_pose_stage(config, workdir, data, writer, graphdef, state)
    finally:
        writer.close()
    if not evaluate or not sharding.is_primary():
        return {}
    if stages == "descriptor":
        from mvkp_jax import descriptor_report
        return descriptor_report.evaluate_descriptor_workdir(config, workdir, data, graphdef,
                                                             state)
    from mvkp_jax import evaluation
    return evaluation.evaluate_workdir(workdir, data=data)
