"""The input check of PoseEstimator: ``ood_score`` against a NumPy reference and hand values,
``in_distribution`` at the validation split's quantile, null (never NaN) for the baseline."""

import json

import numpy as np
import pytest
from flax import nnx

from experiments import predict as predict_cli
from mvkp_jax import inference
from mvkp_jax.data import sources
from mvkp_jax.inference import PoseEstimator


@pytest.fixture(scope="module")
def method(smoke_trained):
    estimator = PoseEstimator.from_checkpoint(smoke_trained.workdir)
    images = sources.load_split(smoke_trained.config, smoke_trained.workdir, "test")["image"]
    return smoke_trained, estimator, images[:3]


def test_ood_statistic_by_hand():
    sims = np.zeros((2, 3, 4, 2), np.float32)  # (B, h, w, m*N): 12 cells per map
    sims[0, 1, 2, 0], sims[0, 0, 0, 1] = 0.9, 0.6   # peak - mean: 0.9 - 0.075, 0.6 - 0.05
    sims[1, :, :, :] = 0.1
    sims[1, 2, 3, 1] = 0.7                           # flat map: 0; 0.7 - (1.1 + 0.7) / 12
    expected = [1 - (0.825 + 0.55) / 2, 1 - (0.0 + 0.7 - 1.8 / 12) / 2]
    np.testing.assert_allclose(inference.ood_statistic(sims), expected, atol=1e-6)


def _numpy_ood(estimator, images):
    """1 - mean_k (max - mean over cells of relu(<q, t_k>)) from the encoder's maps."""
    model = nnx.merge(estimator._graphdef, estimator._state)
    query = np.asarray(model.encoder(np.asarray(images, np.float32)), np.float64)
    desc = np.asarray(estimator.template_desc, np.float64).reshape(-1, query.shape[-1])
    sims = np.maximum(query @ desc.T, 0.0)  # (B, h, w, m*N)
    return 1.0 - (sims.max(axis=(1, 2)) - sims.mean(axis=(1, 2))).mean(axis=-1)


def test_ood_score_matches_numpy_and_the_threshold_is_the_val_quantile(method):
    trained, estimator, images = method
    out = estimator.predict(images, ood=True)
    np.testing.assert_allclose(out["ood_score"], _numpy_ood(estimator, images), atol=1e-5)
    val = sources.load_split(trained.config, trained.workdir, "val")["image"]
    threshold = np.quantile(_numpy_ood(estimator, val[:inference.OOD_REFERENCE_IMAGES]),
                            inference.OOD_QUANTILE)
    assert estimator.ood_threshold == pytest.approx(threshold, abs=1e-5)
    assert list(out["in_distribution"]) == [bool(s <= estimator.ood_threshold)
                                            for s in out["ood_score"]]


def test_the_baseline_reports_unknown_as_null_not_nan(smoke_baseline_trained, tmp_path):
    estimator = PoseEstimator.from_checkpoint(smoke_baseline_trained.workdir)
    images = sources.load_split(smoke_baseline_trained.config, smoke_baseline_trained.workdir,
                                "test")["image"][:2]
    out = estimator.predict(images, ood=True)
    assert np.isnan(out["ood_score"]).all() and list(out["in_distribution"]) == [None, None]
    import cv2

    path = str(tmp_path / "a.png")
    cv2.imwrite(path, np.round(images[0] * 255).astype(np.uint8))
    written, _ = predict_cli.predict_files(estimator, [path], {}, str(tmp_path / "p.jsonl"), 2)
    assert written == 1

    def no_nan(name):
        raise AssertionError(f"{name} in the output")

    (record,) = [json.loads(x, parse_constant=no_nan)
                 for x in (tmp_path / "p.jsonl").read_text().splitlines()]
    assert record["ood_score"] is None and record["in_distribution"] is None
