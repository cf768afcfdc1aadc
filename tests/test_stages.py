"""The stage specs (``mvkp_jax.stages``) and their one runner, ``run_stage``."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import nnx

from experiments.configs import smoke
from mvkp_jax import stages
from mvkp_jax.model_config import encoder_config
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.models.pose_model import CorrespondencePoseModel, ViewpointBaseline
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.experiment_state import stage_train_state
from mvkp_jax.train.writer import MetricWriter, read_metrics

sys.path.insert(0, str(Path(__file__).resolve().parent / "scripts"))
import tiny_training  # noqa: E402


def test_the_three_specs():
    config = smoke.get_config()
    descriptor = stages.descriptor_stage(config)
    assert (descriptor.name, descriptor.section, descriptor.best_metric) == (
        "descriptor", "descriptor", None)
    assert descriptor.replicated_keys == ()
    encoder = descriptor.model()
    assert isinstance(encoder, DescriptorEncoder) and encoder.config == encoder_config(config)

    baseline = stages.baseline_stage(config)
    assert (baseline.name, baseline.section, baseline.best_metric) == (
        "baseline", "pose", "med_err")
    assert isinstance(baseline.model(), ViewpointBaseline)

    _, encoder_state, _ = stage_train_state(config, encoder, "descriptor")
    for finetune, shared in ((True, ("template_images", "template_keypoints")),
                             (False, ("template_desc",))):
        config.pose.finetune_encoder = finetune
        pose = stages.pose_stage(config, encoder_state)
        assert (pose.name, pose.section, pose.best_metric) == ("pose", "pose", "med_err")
        assert pose.replicated_keys == shared


def test_pose_model_starts_from_the_stage_1_encoder():
    config = smoke.get_config()
    encoder = DescriptorEncoder(encoder_config(config), rngs=nnx.Rngs(5))
    _, encoder_state, _ = stage_train_state(config, encoder, "descriptor")
    model = stages.pose_stage(config, encoder_state).model()
    assert isinstance(model, CorrespondencePoseModel)
    _, params, rest = nnx.split(model.encoder, nnx.Param, ...)
    for got, want in ((params, encoder_state.params), (rest, encoder_state.rest)):
        jax.tree.map(np.testing.assert_array_equal, nnx.to_pure_dict(got),
                     nnx.to_pure_dict(want))


def _tiny_spec(batches: list[int], evals: list[int]) -> stages.StageSpec:
    def batch_fn(run):
        def fn(step):
            batches.append(step)
            return tiny_training.batch_fn(step)
        return fn

    def eval_fn(run):
        def fn(st):
            evals.append(int(st.step))
            return {"score": float(len(evals))}
        return fn

    return stages.StageSpec(name="descriptor", section="descriptor",
                            model=lambda: tiny_training.TinyNet(nnx.Rngs(0)),
                            loss_fn=tiny_training.loss_fn, batch_fn=batch_fn,
                            eval_fn=eval_fn)


def _tiny_config(steps: int = 6):
    config = smoke.get_config()
    config.descriptor.steps, config.descriptor.eval_every = steps, 3
    config.log_every, config.checkpoint.every, config.progress = 1, 2, False
    return config


def test_run_stage_trains_checkpoints_logs_and_skips_a_finished_stage(tmp_path):
    config = _tiny_config()
    batches, evals = [], []
    writer = MetricWriter(tmp_path)
    graphdef, state = stages.run_stage(_tiny_spec(batches, evals), config, tmp_path, None,
                                       writer)
    assert int(state.step) == 6 and batches == list(range(6)) and evals == [3, 6]
    assert isinstance(nnx.merge(graphdef, state.params, state.rest), tiny_training.TinyNet)
    assert Checkpointer(tmp_path, "descriptor").latest_step() == 6
    rows = read_metrics(tmp_path, "descriptor")
    assert [r["step"] for r in rows if "loss" in r] == [1, 2, 3, 4, 5, 6]
    assert [r["step"] for r in rows if "val_score" in r] == [3, 6]

    again_batches, again_evals = [], []
    _, restored = stages.run_stage(_tiny_spec(again_batches, again_evals), config, tmp_path,
                                   None, writer)
    writer.close()
    assert int(restored.step) == 6 and again_batches == [] and again_evals == []
    jax.tree.map(np.testing.assert_array_equal, restored.params, state.params)


def test_run_stage_keeps_the_best_by_the_spec_metric(tmp_path):
    config = _tiny_config()
    spec = dataclasses.replace(_tiny_spec([], []), best_metric="score")
    writer = MetricWriter(tmp_path)
    stages.run_stage(spec, config, tmp_path, None, writer)
    writer.close()
    meta = Checkpointer(tmp_path, "descriptor").read_meta(best=True)
    assert meta["step"] == 3  # "score" is minimised: 1.0 at step 3, 2.0 at step 6


@pytest.mark.parametrize("name", ["train_descriptor_stage", "train_pose_stage",
                                  "train_baseline_stage"])
def test_the_stage_functions_stay_importable_from_the_pipeline(name):
    from mvkp_jax import pipeline
    assert getattr(pipeline, name) is getattr(stages, name)
