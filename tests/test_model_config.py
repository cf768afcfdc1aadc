"""model_config maps experiment configs onto the models' typed configs; models/ reads none."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import nnx

from experiments.configs import default, paper, smoke
from mvkp_jax import correspondence, experiment, layout_jitter, model_config
from mvkp_jax.errors import ConfigError
from mvkp_jax.keypoints import get_schema
from mvkp_jax.models import pose_model
from mvkp_jax.models.encoder import DescriptorEncoder, EncoderConfig
from mvkp_jax.models.pose_model import (
    BaselineConfig,
    CorrespondencePoseModel,
    PoseModelConfig,
    ViewpointBaseline,
)
from mvkp_jax.train.config_checks import validate_config

MODELS = Path(pose_model.__file__).parent


def test_models_read_no_experiment_config():
    for path in MODELS.glob("*.py"):
        assert "ml_collections" not in path.read_text(), path


@pytest.mark.parametrize("get_config", [default.get_config, smoke.get_config,
                                        paper.get_config])
def test_pose_model_config_mirrors_the_experiment_config(get_config):
    config = get_config()
    typed = model_config.pose_model_config(config)
    c, e, p = config.model.correspondence, config.model.encoder, config.model.pose
    assert typed.num_keypoints == get_schema(config.category).num_keypoints
    assert typed.num_views == config.model.num_views
    assert typed.encoder == model_config.encoder_config(config)
    assert (typed.encoder.width, typed.encoder.descriptor_dim, typed.encoder.input_size) == (
        e.width, e.descriptor_dim, config.data.image_size)
    assert typed.bins == tuple(p.bins) and typed.pose_bins.counts == tuple(p.bins)
    assert (typed.variant, typed.temperature) == (c.variant, c.temperature)
    assert typed.resize_to == (c.resize_to or None)
    assert (typed.pose_width, typed.use_query_branch, typed.dropout) == (
        p.width, p.use_query_branch, p.dropout)
    assert typed.part_dropout == p.part_dropout
    assert (typed.part_shift, typed.keypoint_shift) == (p.part_shift, p.keypoint_shift)
    assert typed.part_groups == get_schema(config.category).part_groups
    baseline = model_config.baseline_config(config)
    assert (baseline.encoder, baseline.bins, baseline.pose_width, baseline.dropout) == (
        typed.encoder, typed.bins, typed.pose_width, typed.dropout)
    assert model_config.pose_bins(config).counts == tuple(p.bins)
    hash(typed), hash(baseline)  # static model attributes must be hashable


def test_correspondence_size():
    config = default.get_config()
    assert model_config.correspondence_size(config) == DescriptorEncoder.output_size(
        config.data.image_size)
    config.model.correspondence.variant = "authors"
    config.model.correspondence.resize_to = 12
    assert model_config.correspondence_size(config) == 12
    config.model.correspondence.resize_to = 0  # 0: no resize
    assert model_config.pose_model_config(config).resize_to is None
    assert model_config.correspondence_size(config) == DescriptorEncoder.output_size(
        config.data.image_size)


def test_defaults_are_the_default_experiment_config():
    config = default.get_config()
    schema = get_schema(config.category)
    assert model_config.pose_model_config(config) == PoseModelConfig(
        num_keypoints=schema.num_keypoints, part_groups=schema.part_groups)
    assert model_config.baseline_config(config) == BaselineConfig()
    assert model_config.encoder_config(config) == EncoderConfig()


@pytest.mark.parametrize("changes, match", [
    ({"num_views": 0}, "num_views must be >= 1"),
    ({"num_views": 40, "bins": (36, 18, 10)}, "num_views=40 exceeds the 36 azimuth bins"),
    ({"num_keypoints": 0}, "num_keypoints"),
    ({"variant": "cosine"}, "variant must be one of"),
    ({"resize_to": 0}, "resize_to"),
    ({"bins": (36, 18)}, "counts must be"),
    ({"part_dropout": 1.0, "part_groups": ((0, 1),)}, r"part_dropout must be in \[0, 1\)"),
    ({"part_dropout": 0.2}, "part_dropout > 0 needs part_groups"),
    ({"part_shift": 0.1}, "part_shift > 0 needs part_groups"),
    ({"keypoint_shift": 0.05}, "keypoint_shift > 0 needs part_groups"),
    ({"part_shift": 0.6, "part_groups": ((0, 1),)}, r"part_shift must be in \[0, 0.5\]"),
    ({"keypoint_shift": -0.1}, r"keypoint_shift must be in \[0, 0.5\]"),
])
def test_pose_model_config_refuses(changes, match):
    with pytest.raises(ValueError, match=match):
        PoseModelConfig(**{"num_keypoints": 10, **changes})


def test_models_are_built_from_the_typed_configs():
    config = smoke.get_config()
    typed = model_config.pose_model_config(config)
    model = CorrespondencePoseModel(typed, rngs=nnx.Rngs(0))
    assert model.config is typed and model.encoder.config is typed.encoder
    assert (model.num_views, model.num_keypoints) == (typed.num_views, typed.num_keypoints)
    assert model.pose_net.num_maps == typed.num_views * typed.num_keypoints
    assert model.pose_net.input_size == typed.map_size
    assert model.pose_net.use_query_branch == typed.use_query_branch
    no_query = CorrespondencePoseModel(dataclasses.replace(typed, use_query_branch=False),
                                       rngs=nnx.Rngs(0))
    assert not no_query.pose_net.use_query_branch
    built = {stage: experiment.build_model(config, stage, rngs=nnx.Rngs(0))
             for stage in ("descriptor", "pose", "baseline")}
    assert isinstance(built["descriptor"], DescriptorEncoder)
    assert built["pose"].config == typed
    assert isinstance(built["baseline"], ViewpointBaseline)
    assert built["baseline"].config == model_config.baseline_config(config)


def test_part_dropout_acts_in_training_only_and_as_drop_keypoint_groups():
    config = smoke.get_config()
    config.model.pose.part_dropout = 0.5
    typed = model_config.pose_model_config(config)
    model = CorrespondencePoseModel(typed, rngs=nnx.Rngs(0))
    plain = CorrespondencePoseModel(dataclasses.replace(typed, part_dropout=0.0),
                                    rngs=nnx.Rngs(0))
    s, d = typed.image_size, typed.encoder.descriptor_dim
    query = correspondence.l2_normalize(jax.random.normal(jax.random.key(0), (
        4, DescriptorEncoder.output_size(s), DescriptorEncoder.output_size(s), d)))
    templates = correspondence.l2_normalize(jax.random.normal(jax.random.key(1), (
        typed.num_views, typed.num_keypoints, d)))
    for name, logits in model.pose_logits(query, templates).items():     # inference: off
        np.testing.assert_array_equal(logits, plain.pose_logits(query, templates)[name])
    key = jax.random.key(2)
    k_parts, k_rest = jax.random.split(key)
    maps = correspondence.drop_keypoint_groups(
        k_parts, plain.correspondence_maps(query, templates), typed.part_groups,
        num_views=typed.num_views, prob=0.5)
    expected = plain.pose_net(maps, query, train=True, key=k_rest)
    got = model.pose_logits(query, templates, train=True, key=key)
    for name in expected:
        np.testing.assert_allclose(got[name], expected[name], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="key is required"):
        model.pose_logits(query, templates, train=True)


def test_layout_jitter_acts_in_training_only_after_part_dropout():
    config = smoke.get_config()
    config.model.pose.part_dropout = 0.5
    config.model.pose.part_shift, config.model.pose.keypoint_shift = 0.1, 0.05
    typed = model_config.pose_model_config(config)
    model = CorrespondencePoseModel(typed, rngs=nnx.Rngs(0))
    plain = CorrespondencePoseModel(dataclasses.replace(typed, part_dropout=0.0,
                                                        part_shift=0.0, keypoint_shift=0.0),
                                    rngs=nnx.Rngs(0))
    s, d = typed.image_size, typed.encoder.descriptor_dim
    side = DescriptorEncoder.output_size(s)
    query = correspondence.l2_normalize(jax.random.normal(jax.random.key(0), (3, side, side, d)))
    templates = correspondence.l2_normalize(jax.random.normal(jax.random.key(1), (
        typed.num_views, typed.num_keypoints, d)))
    for name, logits in model.pose_logits(query, templates).items():     # inference: off
        np.testing.assert_array_equal(logits, plain.pose_logits(query, templates)[name])
    k_parts, rest = jax.random.split(jax.random.key(2))
    k_layout, k_net = jax.random.split(rest)
    maps = correspondence.drop_keypoint_groups(
        k_parts, plain.correspondence_maps(query, templates), typed.part_groups,
        num_views=typed.num_views, prob=0.5)
    maps = layout_jitter.jitter_layout(k_layout, maps, typed.part_groups,
                                       num_views=typed.num_views, part_shift=0.1,
                                       keypoint_shift=0.05)
    expected = plain.pose_net(maps, query, train=True, key=k_net)
    got = model.pose_logits(query, templates, train=True, key=jax.random.key(2))
    for name in expected:
        np.testing.assert_allclose(got[name], expected[name], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="key is required"):
        model.pose_logits(query, templates, train=True)


@pytest.mark.parametrize("field, value, match", [
    ("part_shift", 0.7, r"part_shift must be in \[0, 0.5\]"),
    ("keypoint_shift", -0.1, r"keypoint_shift must be in \[0, 0.5\]"),
    ("part_dropout", 1.0, r"part_dropout must be in \[0, 1\)"),
])
def test_bad_pose_model_values_stop_the_run_before_any_stage(field, value, match):
    config = smoke.get_config()
    config.model.pose[field] = value
    with pytest.raises(ConfigError, match=match):
        validate_config(config)
    config.method = "baseline"      # the baseline has no correspondence maps to move
    validate_config(config)


def test_configs_without_the_layout_jitter_read_it_as_off():
    config = smoke.get_config()
    del config.model.pose["part_shift"], config.model.pose["keypoint_shift"]
    typed = model_config.pose_model_config(config)
    assert (typed.part_shift, typed.keypoint_shift) == (0.0, 0.0)


def test_parameter_tree_names_are_the_checkpoint_layout():
    """Checkpoints restore by these names: the typed configs must not rename them."""
    config = smoke.get_config()
    for stage, top in (("pose", {"encoder", "pose_net"}), ("baseline", {"encoder", "head"})):
        model = nnx.eval_shape(lambda s=stage: experiment.build_model(config, s,
                                                                      rngs=nnx.Rngs(0)))
        _, params, _ = nnx.split(model, nnx.Param, ...)
        assert set(nnx.to_pure_dict(params)) == top, stage
