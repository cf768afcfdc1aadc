"""An experiment config (``experiments/configs``) mapped onto the models' typed configs.

``models/`` takes frozen dataclasses (``EncoderConfig``, ``PoseModelConfig``,
``BaselineConfig``) and never reads an experiment config; this module is the one place that
knows which experiment fields (``model.*``, ``data.image_size``, ``category``) feed them.
Pipeline, evaluation, inference, ``experiment.build_model``, benchmarks and tests all build
models through it.
"""

from __future__ import annotations

import ml_collections

from mvkp_jax.config_schema import legacy_value
from mvkp_jax.errors import ConfigError
from mvkp_jax.geometry import PoseBins, make_pose_bins
from mvkp_jax.keypoints import get_schema
from mvkp_jax.models.encoder import ENCODER_LAYERS, EncoderConfig
from mvkp_jax.models.pose_model import BaselineConfig, PoseModelConfig


def encoder_config(config: ml_collections.ConfigDict) -> EncoderConfig:
    """``model.encoder`` and ``data.image_size`` -> the encoder's hyper-parameters."""
    e = config.model.encoder
    return EncoderConfig(width=float(e.width), descriptor_dim=int(e.descriptor_dim),
                         use_conv_stn=bool(e.use_conv_stn),
                         input_size=int(config.data.image_size),
                         c5_kernel=int(e.get("c5_kernel", 3)),
                         stn_loc_convs=int(e.get("stn_loc_convs", 2)),
                         global_context=bool(e.get("global_context", False)),
                         edge_classes=(len(get_schema(config.category).edges)
                                       if edge_classification_weight(config) > 0 else 0))


def edge_classification_weight(config: ml_collections.ConfigDict) -> float:
    """``descriptor.edge_classification_weight`` (0 in configs older than the field), checked:
    the auxiliary loss classifies the skeleton points, so it needs skeleton supervision."""
    weight = float(config.descriptor.get("edge_classification_weight", 0.0))
    if weight < 0:
        raise ConfigError(f"descriptor.edge_classification_weight must be >= 0; got {weight}")
    if weight > 0 and str(config.descriptor.get("supervision", "skeleton")) != "skeleton":
        raise ConfigError("descriptor.edge_classification_weight > 0 classifies the skeleton "
                          "points: it needs descriptor.supervision='skeleton'")
    return weight


def _bins(config: ml_collections.ConfigDict) -> tuple[int, ...]:
    return tuple(int(n) for n in config.model.pose.bins)


def pose_model_config(config: ml_collections.ConfigDict) -> PoseModelConfig:
    """The method's model (``CorrespondencePoseModel``) of an experiment config."""
    c, p = config.model.correspondence, config.model.pose
    resize_to = c.get("resize_to", None)  # 0 / None: no resize
    schema = get_schema(config.category)
    return PoseModelConfig(
        num_keypoints=schema.num_keypoints,
        num_views=int(config.model.num_views), encoder=encoder_config(config),
        bins=_bins(config), variant=str(c.variant), temperature=float(c.temperature),
        resize_to=int(resize_to) if resize_to else None,
        similarity_channels=bool(legacy_value(config,
                                              "model.correspondence.similarity_channels")),
        keypoint_summary=bool(legacy_value(config, "model.pose.keypoint_summary")),
        pose_width=float(p.width), use_query_branch=bool(p.use_query_branch),
        dropout=float(p.dropout),
        part_dropout=float(legacy_value(config, "model.pose.part_dropout")),
        part_groups=schema.part_groups,
        part_shift=float(legacy_value(config, "model.pose.part_shift")),
        keypoint_shift=float(legacy_value(config, "model.pose.keypoint_shift")))


def baseline_config(config: ml_collections.ConfigDict) -> BaselineConfig:
    """The baseline's model (``ViewpointBaseline``) of an experiment config."""
    p = config.model.pose
    return BaselineConfig(encoder=encoder_config(config), bins=_bins(config),
                          pose_width=float(p.width), dropout=float(p.dropout))


def pose_bins(config: ml_collections.ConfigDict) -> PoseBins:
    """The angle binning of the pose heads (``model.pose.bins``)."""
    return make_pose_bins(_bins(config))


def correspondence_size(config: ml_collections.ConfigDict) -> int:
    """Side of the correspondence maps fed to the pose network."""
    return pose_model_config(config).map_size


def uses_test_time_flip(config: ml_collections.ConfigDict, override: bool | None = None) -> bool:
    """``pose.test_time_flip``: predict from the image and its mirror (``test_time_flip``);
    ``override`` (not None) wins. Workdirs written before the option existed lack it and keep
    predicting without it (their ``calibration.json`` was fitted that way)."""
    if override is not None:
        return bool(override)
    return bool(legacy_value(config, "pose.test_time_flip"))


def finetune_encoder_from(config: ml_collections.ConfigDict) -> str:
    """``pose.finetune_encoder_from``: with the encoder otherwise frozen in stage 2, the first
    of its ``ENCODER_LAYERS`` that stage 2 trains (it and those above it; the layers below
    stay frozen, and their outputs are what the feature cache holds); "" when none is."""
    start = str(legacy_value(config, "pose.finetune_encoder_from"))
    if start and start not in ENCODER_LAYERS:
        raise ConfigError(f"pose.finetune_encoder_from must be '' or one of {ENCODER_LAYERS}; "
                          f"got {start!r}")
    if start and config.pose.finetune_encoder:
        raise ConfigError("pose.finetune_encoder_from is for a frozen encoder "
                          "(pose.finetune_encoder=False); with finetune_encoder=True every "
                          "layer is trained already")
    return start
