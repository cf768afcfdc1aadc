"""Stage 2 with the encoder trained from one layer on: the encoder's split is exact, only the
layers from that one on can move, and the cached loss equals the uncached one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from experiments.configs import smoke
from mvkp_jax import losses
from mvkp_jax.errors import ConfigError
from mvkp_jax.model_config import finetune_encoder_from, pose_bins, pose_model_config
from mvkp_jax.models.encoder import ENCODER_LAYERS
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train import feature_cache
from mvkp_jax.train import pose as stage2
from mvkp_jax.train.experiment_state import frozen_encoder_prefixes, stage_train_state
from mvkp_jax.train.state import freeze_mask


def _model_and_batch(seed=0, b=3):
    config = smoke.get_config()
    model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(seed))
    rng = np.random.default_rng(seed)
    size = int(config.data.image_size)
    m, n = model.num_views, model.num_keypoints
    batch = {"image": jnp.asarray(rng.uniform(0, 1, (b, size, size, 3)), jnp.float32),
             "angles": jnp.asarray([[10, 5, 0], [200, 20, -3], [90, 0, 4]][:b], jnp.float32),
             "template_images": jnp.asarray(rng.uniform(0, 1, (m, size, size, 3)), jnp.float32),
             "template_keypoints": jnp.asarray(rng.uniform(4, size - 4, (m, n, 2)),
                                               jnp.float32)}
    return config, model, batch


@pytest.mark.parametrize("layer", ENCODER_LAYERS)
def test_from_layer_of_layer_input_is_the_encoder(layer):
    _, model, batch = _model_and_batch()
    encoder = model.encoder
    np.testing.assert_allclose(encoder.from_layer(encoder.layer_input(batch["image"], layer),
                                                  layer), encoder(batch["image"]),
                               rtol=1e-6, atol=1e-6)


def test_unknown_layer_and_bad_combinations_are_refused():
    _, model, batch = _model_and_batch()
    with pytest.raises(ValueError, match="unknown encoder layer 'inception5b'"):
        model.encoder.layer_input(batch["image"], "inception5b")
    config = smoke.get_config()
    config.pose.finetune_encoder, config.pose.finetune_encoder_from = False, "fc"
    with pytest.raises(ConfigError, match="finetune_encoder_from must be"):
        finetune_encoder_from(config)
    config.pose.finetune_encoder, config.pose.finetune_encoder_from = True, "head"
    with pytest.raises(ConfigError, match="finetune_encoder=False"):
        finetune_encoder_from(config)


def test_only_the_layers_from_the_start_are_trained():
    config, model, _ = _model_and_batch()
    config.pose.finetune_encoder = False
    config.pose.finetune_encoder_from = "inception4a"
    frozen = frozen_encoder_prefixes(config)
    assert frozen == tuple(f"encoder.{n}" for n in ENCODER_LAYERS[:5])
    _, params, _ = nnx.split(model, nnx.Param, ...)
    mask = nnx.to_pure_dict(freeze_mask(params, frozen))
    for name in ENCODER_LAYERS:
        want = "train" if name in ("inception4a", "head") else "frozen"
        assert set(jax.tree.leaves(mask["encoder"][name])) == {want}, name
    assert set(jax.tree.leaves({k: v for k, v in mask.items() if k != "encoder"})) == {"train"}
    config.pose.finetune_encoder_from = ""
    assert frozen_encoder_prefixes(config) == ("encoder",)
    config.pose.finetune_encoder = True
    assert frozen_encoder_prefixes(config) == ()

    # One optimiser step: the frozen layers do not move, the trained ones do.
    config.pose.finetune_encoder, config.pose.finetune_encoder_from = False, "inception4a"
    graphdef, state, tx = stage_train_state(config, model, "pose")
    grads = jax.tree.map(jnp.ones_like, state.params)
    updates, _ = tx.update(grads, state.opt_state, state.params)
    moved = nnx.to_pure_dict(jax.tree.map(lambda u: bool(jnp.any(u != 0)), updates))
    assert not any(jax.tree.leaves(moved["encoder"]["conv3"]))
    assert all(jax.tree.leaves(moved["encoder"]["inception4a"]))
    assert all(jax.tree.leaves(moved["encoder"]["head"]))


def _params_grad(loss_fn, model, batch, key):
    graphdef, params, rest = nnx.split(model, nnx.Param, ...)
    return jax.grad(lambda p: loss_fn(nnx.merge(graphdef, p, rest, copy=True), batch, key)[0])(
        params)


def test_cached_partial_loss_equals_the_uncached_one_and_the_frozen_part_gets_no_gradient():
    config, model, batch = _model_and_batch(seed=1)
    bins = pose_bins(config)
    pose_loss = losses.get_pose_loss("render_for_cnn")
    layer = "inception4a"
    uncached = stage2.make_pose_loss_fn(pose_loss, bins, finetune_encoder=False,
                                        finetune_from=layer)
    cached = feature_cache.make_cached_pose_loss_fn(pose_loss, bins, finetune_from=layer)
    key = jax.random.key(3)
    want, _ = uncached(model, batch, key)
    _, k_drop = jax.random.split(key)  # the uncached loss keeps one half for dropout
    inputs = {"query_inputs": model.encoder.layer_input(batch["image"], layer),
              "template_inputs": model.encoder.layer_input(batch["template_images"], layer),
              "template_keypoints": batch["template_keypoints"], "angles": batch["angles"]}
    got, _ = cached(model, inputs, k_drop)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    grads = nnx.to_pure_dict(_params_grad(uncached, model, batch, key))
    assert not any(float(jnp.abs(g).max()) for g in jax.tree.leaves(grads["encoder"]["conv1"]))
    assert float(jnp.abs(grads["encoder"]["head"]["kernel"]).max()) > 0
    assert max(float(jnp.abs(g).max()) for g in jax.tree.leaves(
        grads["encoder"]["inception4a"])) > 0
