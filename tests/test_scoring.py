"""Scoring (``mvkp_jax.scoring``) on constructed inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mvkp_jax import scoring
from mvkp_jax.correspondence import grid_to_keypoints


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def test_nearest_neighbour_errors_on_a_shifted_map():
    rng = np.random.default_rng(0)
    desc1 = _unit(rng.normal(size=(1, 6, 7, 16))).astype(np.float32)
    desc2 = np.roll(desc1, shift=(1, 2), axis=(1, 2))  # cell (i, j) moves to (i + 1, j + 2)
    cells = np.array([[[0, 0], [3, 2], [4, 3]]], np.float32)        # (u, v) = (col, row)
    points1 = np.asarray(grid_to_keypoints(cells, 4))
    true2 = np.asarray(grid_to_keypoints(cells + np.array([2, 1]), 4))
    errors = scoring.nearest_neighbour_errors(desc1, desc2, points1, true2, stride=4)
    np.testing.assert_allclose(errors, 0.0, atol=1e-5)
    # A wrong "true" point one cell to the right scores exactly one stride.
    errors = scoring.nearest_neighbour_errors(desc1, desc2, points1, true2 + [4.0, 0.0],
                                              stride=4)
    np.testing.assert_allclose(errors, 4.0, atol=1e-5)
    assert scoring.pck(np.array([[1.0, 5.0, 9.0]]), np.array([[True, True, False]]),
                       (4, 8)) == {"pck_4": 0.5, "pck_8": 1.0}
    with pytest.raises(ValueError, match="no valid"):
        scoring.pck(np.ones((1, 2)), np.zeros((1, 2), bool), (4,))


def test_predict_angles_pads_the_last_batch_and_decodes():
    from mvkp_jax.geometry import make_pose_bins

    bins = make_pose_bins((36, 18, 10))
    calls = []

    def logits_fn(images):
        calls.append(images.shape)
        b = images.shape[0]
        # Peak on bin 3 (azimuth 35 deg), bin 9 (elevation 2.5), bin 5 (tilt 2.5).
        return {"azimuth": jnp.tile(jax.nn.one_hot(3, 36) * 50, (b, 1)),
                "elevation": jnp.tile(jax.nn.one_hot(9, 18) * 50, (b, 1)),
                "tilt": jnp.tile(jax.nn.one_hot(5, 10) * 50, (b, 1))}

    angles, conf = scoring.predict_angles(logits_fn, np.zeros((5, 4, 4, 3), np.float32), bins,
                                          batch_size=4, method="argmax")
    assert calls == [(4, 4, 4, 3), (4, 4, 4, 3)]
    np.testing.assert_allclose(angles, np.tile([35.0, 2.5, 2.5], (5, 1)), atol=1e-4)
    assert conf.shape == (5,) and np.all(conf > 0.99)
    errors, metrics = scoring.score_predictions(angles, np.tile([35.0, 2.5, 2.5], (5, 1)))
    assert metrics["med_err"] < 1e-3 and metrics["acc_pi_6"] == 1.0


def test_evaluate_scores_any_predict_function():
    true = np.array([[10.0, 0.0, 0.0], [20.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    arrays = {"image": np.zeros((3, 4, 4, 3), np.float32), "angles": true}

    def predict_fn(images):
        return {"angles": true + [[5.0, 0, 0], [50.0, 0, 0], [0.0, 0, 0]],
                "confidence": np.ones(len(images))}

    predictions, metrics = scoring.evaluate(predict_fn, arrays)
    np.testing.assert_allclose(predictions["error_deg"], [5.0, 50.0, 0.0], atol=1e-4)
    assert set(predictions) == {"predicted", "true", "error_deg", "confidence"}
    assert metrics["n"] == 3 and "ci95" not in metrics
    assert metrics["acc_pi_6"] == np.float64(2 / 3) or abs(metrics["acc_pi_6"] - 2 / 3) < 1e-9
    _, with_ci = scoring.evaluate(predict_fn, arrays, intervals=True)
    assert set(with_ci["ci95"]) >= {"med_err", "acc_pi_6"}
    assert with_ci["ci95_resampled"] == "images"


def test_evaluate_resamples_the_objects_when_the_split_knows_them():
    from mvkp_jax.bootstrap import metric_intervals
    rng = np.random.default_rng(0)
    instances = np.repeat(np.arange(30), 8)  # 8 views of each of 30 objects
    true = np.zeros((240, 3))
    true[:, 0] = rng.uniform(0.0, 360.0, 240)
    offset = np.repeat(rng.choice([5.0, 90.0], 30), 8)  # each object right or wrong in all views
    arrays = {"image": np.zeros((240, 2, 2, 3), np.float32), "angles": true,
              "instance": instances}

    def predict_fn(images):
        return {"angles": true + offset[:, None] * [1.0, 0.0, 0.0]}

    predictions, metrics = scoring.evaluate(predict_fn, arrays, intervals=True)
    np.testing.assert_array_equal(predictions["instance"], instances)
    assert metrics["n_instances"] == 30 and metrics["ci95_resampled"] == "instances"
    expected = metric_intervals(predictions["error_deg"], groups=instances)
    assert metrics["ci95"]["acc_pi_6"] == pytest.approx(list(expected["acc_pi_6"]))
    by_image = metric_intervals(predictions["error_deg"])["acc_pi_6"]
    low, high = metrics["ci95"]["acc_pi_6"]
    assert high - low > 2.0 * (by_image[1] - by_image[0])  # ~sqrt(8) wider


def test_real_photographs_without_object_ids_resample_images_not_one_group():
    """Real data sets carry instance -1 on every image: one 'group' of all images would
    make every resample the whole set and the interval zero wide."""
    from mvkp_jax.bootstrap import metric_intervals
    rng = np.random.default_rng(1)
    true = np.zeros((200, 3))
    true[:, 0] = rng.uniform(0.0, 360.0, 200)
    noise = rng.choice([3.0, 100.0], 200)
    arrays = {"image": np.zeros((200, 2, 2, 3), np.float32), "angles": true,
              "instance": np.full(200, -1, np.int32)}

    def predict_fn(images):
        return {"angles": true + noise[:, None] * [1.0, 0.0, 0.0]}

    predictions, metrics = scoring.evaluate(predict_fn, arrays, intervals=True)
    assert metrics["ci95_resampled"] == "images" and "n_instances" not in metrics
    expected = metric_intervals(predictions["error_deg"])["acc_pi_6"]
    assert metrics["ci95"]["acc_pi_6"] == pytest.approx(list(expected))
    assert expected[1] - expected[0] > 0.08  # about 2 x 1.96 x sqrt(0.25 / 200) = 0.14
    # Passed as groups directly, unknown objects are groups of one: an image bootstrap.
    alone = metric_intervals(predictions["error_deg"], groups=arrays["instance"],
                             num_resamples=4000)["acc_pi_6"]
    assert alone[1] - alone[0] == pytest.approx(expected[1] - expected[0], rel=0.2)


def _run(true, instance=None):
    return {"true": true, **({} if instance is None else {"instance": instance})}


def test_paired_groups_takes_the_ids_of_any_run_that_has_them():
    true = np.random.default_rng(0).uniform(0, 360, (12, 3))
    instance = np.repeat(np.arange(4), 3)
    # A run from before instance ids (no "instance") scored the same images as one with ids.
    for runs in ({"old": _run(true), "new": _run(true, instance)},
                 {"new": _run(true, instance), "old": _run(true + 1e-5)}):
        np.testing.assert_array_equal(scoring.paired_groups(runs), instance)
    assert scoring.paired_groups({"a": _run(true), "b": _run(true)}) is None
    # Real photographs (instance -1) and a single object name no groups: resample images.
    minus_one = np.full(12, -1)
    assert scoring.paired_groups({"a": _run(true, minus_one), "b": _run(true)}) is None
    assert scoring.paired_groups({"a": _run(true, np.zeros(12, int))}) is None


@pytest.mark.parametrize("other", ["angles", "ids", "length"])
def test_paired_groups_refuses_runs_scored_on_other_images(other):
    true = np.random.default_rng(1).uniform(0, 360, (12, 3))
    instance = np.repeat(np.arange(4), 3)
    shifted = {"angles": _run(true[::-1], instance), "ids": _run(true, instance[::-1]),
               "length": _run(true[:6], instance[:6])}[other]
    # The mismatch is found whether or not a run in between lacks the ids.
    with pytest.raises(ValueError, match="c was scored on other images than a"):
        scoring.paired_groups({"a": _run(true, instance), "b": _run(true), "c": shifted})
    assert scoring.same_images(true, true + 5e-4) and not scoring.same_images(true, true + 0.01)
