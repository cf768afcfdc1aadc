"""End to end on tiny images: both stages, the baseline, evaluation, inference, the CLIs."""

import json
import shutil
from pathlib import Path

import cv2
import jax
import numpy as np
import pytest
from flax import nnx

from experiments import predict as predict_cli
from experiments.configs import smoke
from mvkp_jax import losses, pipeline
from mvkp_jax import workdir as wd
from mvkp_jax.data.batch import make_pair_batch
from mvkp_jax.data.sources import prepare_data
from mvkp_jax.evaluation import load_predictions
from mvkp_jax.experiment import restore_model
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.metrics import azimuth_error_modes, pose_errors_deg
from mvkp_jax.model_config import encoder_config, pose_bins, pose_model_config
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train import descriptor as stage1
from mvkp_jax.train import pose as stage2
from mvkp_jax.train.checkpoint import CheckpointError
from mvkp_jax.train.experiment_state import stage_train_state
from mvkp_jax.train.state import make_train_step
from mvkp_jax.train.writer import read_metrics


@pytest.fixture
def trained(smoke_trained):
    """The smoke config, its trained and evaluated workdir (conftest, shared and read-only)
    and the report train_and_evaluate returned."""
    return (smoke_trained.config.copy_and_resolve_references(), smoke_trained.workdir,
            smoke_trained.report)


def test_report_files_and_metrics(trained):
    config, workdir, report = trained
    metrics = report["per_class"]["chair"]
    assert metrics["n"] == len(prepare_data(config, workdir).test)
    # The legacy score is the geodesic error / sqrt 2, so its median is smaller.
    assert report["legacy_sqrt2"]["chair"]["med_err"] == pytest.approx(
        metrics["med_err"] / np.sqrt(2), rel=1e-6)
    saved = json.loads((workdir / "report" / "report.json").read_text())
    assert saved["per_class"]["chair"]["med_err"] == pytest.approx(metrics["med_err"])
    for rel in report["plots"]:
        assert (workdir / rel).stat().st_size > 1000, rel
    assert "| chair |" in (workdir / "report" / "report.md").read_text()
    per_image = load_predictions(workdir)
    # Error modes of every scored split, from its saved predictions, and their picture.
    assert set(report["error_modes"]) == {"test", *report["shifted_splits"]}
    for split, modes in report["error_modes"].items():
        saved = load_predictions(workdir, split)
        assert modes == azimuth_error_modes(saved["predicted"], saved["true"])
        assert modes["correct"] == pytest.approx(np.mean(saved["error_deg"] < 30))
    assert "report/azimuth_offsets.png" in report["plots"]
    assert "| test_ood |" in (workdir / "report" / "report.md").read_text().split(
        "Error modes")[1]
    assert per_image["error_deg"].shape == (metrics["n"],)
    assert np.median(per_image["error_deg"]) == pytest.approx(metrics["med_err"])
    np.testing.assert_allclose(per_image["error_deg"],
                               pose_errors_deg(per_image["predicted"], per_image["true"]))
    low, high = metrics["ci95"]["med_err"]
    assert low <= metrics["med_err"] <= high
    for stage in ("descriptor", "pose"):
        steps = [r["step"] for r in read_metrics(workdir, stage) if "loss" in r]
        assert steps[-1] == config[stage].steps


def test_report_scores_up_to_the_models_symmetry(trained):
    config, workdir, report = trained
    from mvkp_jax.analysis.symmetry import rescore_workdir
    from mvkp_jax.data.sources import load_split, synthetic_root
    from mvkp_jax.shapes import symmetry

    sym = report["symmetry_aware"]
    assert sym["n"] == report["per_class"]["chair"]["n"]
    assert sym["acc_pi_6"] >= report["per_class"]["chair"]["acc_pi_6"]
    per_image = load_predictions(workdir)
    meta = json.loads((synthetic_root(config, workdir) / "meta.json").read_text())
    orders = symmetry.instance_symmetry_orders(
        "chair", meta["instance_params"], load_split(config, workdir, "test")["instance"])
    np.testing.assert_array_equal(per_image["symmetry_order"], orders)
    assert np.all(per_image["symmetric_error_deg"] <= per_image["error_deg"] + 1e-9)
    for name, shifted in report["shifted_splits"].items():
        assert "acc_pi_6_ratio" in shifted["symmetry_aware"], name
    # Re-scoring the saved predictions gives what the report says.
    rescored = rescore_workdir(str(workdir))
    assert rescored["test"]["symmetry_aware"]["acc_pi_6"] == pytest.approx(sym["acc_pi_6"])
    assert rescored["test_ood"]["symmetry_aware"]["acc_pi_6"] == pytest.approx(
        report["shifted_splits"]["test_ood"]["symmetry_aware"]["acc_pi_6"])
    assert "ratio_symmetry_aware" in rescored["test_ood"]
    assert "up to symmetry" in (workdir / "report" / "report.md").read_text()


def test_fit_gap_scores_as_the_report_and_writes_nothing(trained):
    """``fit_gap`` over a whole split gives the report's own scores of it, and leaves the
    workdir as it was."""
    from mvkp_jax.analysis import fit_gap as fit_gap_plan

    config, workdir, report = trained
    before = {p: p.stat().st_mtime_ns for p in workdir.rglob("*") if p.is_file()}
    got = fit_gap_plan.fit_gap(workdir, ["train", "test"], sample_size=100_000)
    metrics = report["per_class"]["chair"]
    assert got["test"]["n"] == metrics["n"]
    assert got["test"]["metrics"]["acc_pi_6"] == pytest.approx(metrics["acc_pi_6"])
    assert got["test"]["metrics"]["med_err"] == pytest.approx(metrics["med_err"], abs=1e-3)
    assert got["train"]["n"] == len(prepare_data(config, workdir).train)
    assert got["train"]["minus_last"]["acc_pi_6"]["difference"] == pytest.approx(
        got["train"]["metrics"]["acc_pi_6"] - metrics["acc_pi_6"])
    assert {p: p.stat().st_mtime_ns for p in workdir.rglob("*") if p.is_file()} == before


def test_rerun_of_a_finished_workdir_trains_nothing(trained, tmp_path):
    config, shared, _ = trained
    workdir = shutil.copytree(shared, tmp_path / "copy")
    before = len(read_metrics(workdir))
    pipeline.train_and_evaluate(config, workdir, evaluate=False)
    after = read_metrics(workdir)[before:]
    assert all("loss" not in r for r in after), "a finished stage was trained again"


def test_estimator_predicts_what_evaluation_scored(trained):
    config, workdir, _ = trained
    estimator = PoseEstimator.from_checkpoint(workdir)
    images = prepare_data(config, workdir).split_arrays("test")["image"][:3]
    result = estimator.predict(images)
    assert set(result) == {"azimuth", "elevation", "tilt", "confidence", "raw_confidence",
                           "calibrated"}
    assert np.all((result["azimuth"] >= 0) & (result["azimuth"] < 360))
    assert np.all((result["confidence"] > 0) & (result["confidence"] <= 1))
    # uint8 input gives the same answer as the float image it came from.
    as_uint8 = np.round(images * 255).astype(np.uint8)
    again = estimator.predict(as_uint8)
    np.testing.assert_allclose(again["azimuth"], result["azimuth"], atol=1e-3)
    # Cached template descriptors give the same logits as recomputing them.
    views = estimator.model.num_views
    from mvkp_jax.workdir import load_templates as load_template_views
    t = load_template_views(workdir)
    assert t["image"].shape[0] == views
    cached = estimator.logits_fn(images)
    fresh = estimator.logits_uncached(images, t["image"], t["keypoints"])
    np.testing.assert_allclose(cached["azimuth"], fresh["azimuth"], atol=1e-5)


def test_predict_cli_skips_undecodable_images(trained, tmp_path):
    config, workdir, _ = trained
    images = prepare_data(config, workdir).split_arrays("test")["image"][:2]
    for i, img in enumerate(images):
        cv2.imwrite(str(tmp_path / f"crop{i}.png"),
                    cv2.cvtColor((img * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    (tmp_path / "broken.png").write_bytes(b"not a png")
    paths = sorted(str(p) for p in tmp_path.glob("*.png"))
    out = tmp_path / "pred.jsonl"
    estimator = PoseEstimator.from_checkpoint(workdir)
    written, skipped = predict_cli.predict_files(estimator, paths, {}, str(out), 2)
    assert written == 2 and skipped == [str(tmp_path / "broken.png")]
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [Path(r["image"]).name for r in lines] == ["crop0.png", "crop1.png"]
    for r in lines:
        assert set(r) == {"image", "azimuth", "elevation", "tilt", "confidence",
                          "raw_confidence", "calibrated", "ood_score", "in_distribution"}
    # PNG round trip is lossless up to uint8 quantisation: same answer as in memory.
    direct = estimator.predict(images)
    np.testing.assert_allclose([r["azimuth"] for r in lines], direct["azimuth"], atol=1e-2)


def test_corrupt_or_missing_checkpoint_errors(trained, tmp_path):
    _, workdir, _ = trained
    copy = tmp_path / "copy"
    shutil.copytree(workdir, copy)
    for path in (copy / "checkpoints").rglob("*"):
        if path.is_file() and path.parts[-2] != "meta" and "pose" in str(path):
            path.write_bytes(b"\0" * 8)
    with pytest.raises(CheckpointError, match="pose"):
        PoseEstimator.from_checkpoint(copy)
    with pytest.raises(FileNotFoundError, match="config.json"):
        PoseEstimator.from_checkpoint(tmp_path / "nothing_here")


def test_template_pool_cache_follows_the_seed(trained, tmp_path):
    config, workdir, _ = trained
    copy = tmp_path / "copy"
    shutil.copytree(workdir, copy)
    first = prepare_data(config, copy).template_pool
    reseeded = config.copy_and_resolve_references()
    reseeded.seed = config.seed + 1
    # The workdir's own image set was made with the old seed and is refused for another one;
    # given as data.root it is used as it is, so only the render cache is exercised here.
    reseeded.data.root = str(copy / "data" / config.category)
    second = prepare_data(reseeded, copy).template_pool
    # Another seed draws other random template views instead of reusing the cached ones.
    assert not np.allclose(first["angles"], second["angles"])
    np.testing.assert_array_equal(prepare_data(config, copy).template_pool["angles"],
                                  first["angles"])


def test_baseline_trains_and_evaluates(smoke_baseline_trained):
    # conftest trained it: the smoke config as the baseline, 2 + 2 steps
    config, workdir = smoke_baseline_trained.config, smoke_baseline_trained.workdir
    assert config.method == "baseline" and config.descriptor.steps == config.pose.steps == 2
    report = smoke_baseline_trained.report
    assert report["method"] == "baseline"
    assert report["per_class"]["chair"]["med_err"] == pytest.approx(
        np.median(load_predictions(workdir)["error_deg"]))
    steps = [r["step"] for r in read_metrics(workdir, "baseline") if "loss" in r]
    assert steps[-1] == 4  # the method's budget: descriptor + pose steps


def _fit(model, config, stage, loss_fn, batch, steps):
    graphdef, state, tx = stage_train_state(config, model, stage)
    step = make_train_step(graphdef=graphdef, tx=tx, loss_fn=loss_fn)
    losses_seen = []
    for _ in range(steps):
        state, metrics = step(state, batch)
        losses_seen.append(float(metrics["loss"]))
    return losses_seen


def test_both_stages_overfit_a_small_batch(trained):
    config, workdir, _ = trained
    config = smoke.get_config()
    config.descriptor.schedule = config.pose.schedule = "constant"
    config.pose.weight_decay = 0.0
    data = prepare_data(config, workdir)
    images = data.train.batch(np.arange(4))
    pool = {k: v[:4] for k, v in data.template_pool.items()}

    encoder = DescriptorEncoder(encoder_config(config), rngs=nnx.Rngs(0))
    loss_fn = stage1.make_descriptor_loss_fn(
        losses.get_loss("contrastive", hard_fraction=0.0), stride=4)
    seen = _fit(encoder, config, "descriptor", loss_fn, make_pair_batch(images, pool), 25)
    assert seen[-1] < 0.6 * seen[0], seen

    model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(1))
    views = data.template_views
    desc = model.template_descriptors(views["image"], views["keypoints"])
    pose_loss = losses.get_pose_loss("cross_entropy")
    loss_fn = stage2.make_pose_loss_fn(pose_loss, pose_bins(config), finetune_encoder=False)
    batch = {"image": images["image"], "angles": images["angles"], "template_desc": desc}
    seen = _fit(model, config, "pose", loss_fn, batch, 25)
    assert seen[-1] < 0.5 * seen[0], seen


def test_stage_2_seeds_change_the_result_and_the_same_seed_reproduces_it(trained, tmp_path):
    """Stage 2 alone from the trained stage 1 (as the seeded ablations run it)."""
    config, workdir, _ = trained
    reference = load_predictions(workdir)["predicted"]
    predictions = {}
    for name, seed in (("seed1", 1), ("seed1_again", 1)):
        run = tmp_path / name
        wd.copy_stage(workdir, run, "descriptor")
        reseeded = config.copy_and_resolve_references()
        reseeded.seed = seed
        reseeded.data.root = str(workdir / "data" / config.category)
        pipeline.train_and_evaluate(reseeded, run)
        predictions[name] = load_predictions(run)["predicted"]
    np.testing.assert_array_equal(predictions["seed1"], predictions["seed1_again"])
    assert not np.allclose(predictions["seed1"], reference)


def test_stage_2_fine_tunes_only_the_layers_from_finetune_encoder_from(trained, tmp_path):
    """A frozen encoder with its head trained on cached inputs (and the mirror flip): the
    layers below the head keep stage 1's values, the head moves, and the model predicts."""
    config, workdir, _ = trained
    run = tmp_path / "head"
    wd.copy_stage(workdir, run, "descriptor")
    partial = config.copy_and_resolve_references()
    partial.data.root = str(workdir / "data" / config.category)
    partial.pose.finetune_encoder, partial.pose.finetune_encoder_from = False, "head"
    partial.pose.feature_cache, partial.pose.feature_cache_copies = True, 2
    partial.data.augment.flip_prob = 0.5
    report = pipeline.train_and_evaluate(partial, run)
    assert np.isfinite(report["per_class"]["chair"]["med_err"])
    assert len(list((run / "cache").glob("stage2_features_*.npz"))) == 1
    _, stage1_encoder, _ = restore_model(run, "descriptor")
    _, pose_model, _ = restore_model(run, "pose")
    before = nnx.to_pure_dict(nnx.state(stage1_encoder, nnx.Param))
    after = nnx.to_pure_dict(nnx.state(pose_model.encoder, nnx.Param))
    for layer in set(before) - {"head"}:
        jax.tree.map(np.testing.assert_array_equal, after[layer], before[layer])
    assert not np.allclose(after["head"]["kernel"], before["head"]["kernel"])
