"""mvkp_jax.analysis.input_probe: oracle maps by hand, and a probe run on the smoke model."""

from __future__ import annotations

import numpy as np
import pytest

from mvkp_jax.analysis import input_probe


def test_oracle_maps_by_hand():
    """Keypoint 0 at pixel (4.5, 8.5) sits on cell (x 1, y 2) at stride 4: its map peaks
    there and is symmetric about it; keypoint 1 is hidden (a zero map); the N maps repeat
    for each of the m views, channel view * N + k."""
    kp = np.array([[[4.5, 8.5], [10.0, 3.0]]])
    maps = input_probe.oracle_maps(kp, np.array([[True, False]]), size=5, views=3, sigma=0.7)
    assert maps.shape == (1, 5, 5, 6) and maps.dtype == np.float32
    m0 = maps[0, :, :, 0]
    assert np.unravel_index(np.argmax(m0), m0.shape) == (2, 1)     # (row y, column x)
    assert m0.sum() == pytest.approx(1.0, abs=1e-6)
    assert m0[2, 0] == pytest.approx(m0[2, 2]) and m0[1, 1] == pytest.approx(m0[3, 1])
    g = np.exp(-1 / (2 * 0.7 ** 2))                                  # one cell off, one axis
    assert m0[2, 2] / m0[2, 1] == pytest.approx(g, rel=1e-5)
    assert not maps[0, :, :, 1].any()
    for view in (1, 2):
        np.testing.assert_array_equal(maps[..., 2 * view:2 * view + 2], maps[..., 0:2])


def test_probe_trains_on_oracle_maps_and_refuses_a_missing_cache(smoke_trained):
    curve = input_probe.probe(smoke_trained.workdir, "oracle", steps=2, every=1)
    assert [c["step"] for c in curve] == [1, 2]
    for c in curve:
        assert np.isfinite(c["loss"]) and 0.0 <= c["val_acc_pi_6"] <= 1.0
        assert 0.0 <= c["val_med_err"] <= 180.0
    # The smoke model fine-tunes its encoder in stage 2, so it has no frozen-feature cache.
    with pytest.raises(FileNotFoundError, match="no stage-2 feature cache"):
        input_probe.probe(smoke_trained.workdir, "cached", steps=1)
    with pytest.raises(ValueError, match="inputs must be one of"):
        input_probe.probe(smoke_trained.workdir, "bogus")
    with pytest.raises(ValueError, match="temperature"):
        input_probe.probe(smoke_trained.workdir, "oracle", temperature=0.1)


def test_time_to_accuracy_curve_by_hand(tmp_path):
    """Minutes count from the first timed row (stage 1's), and only stage-2 evaluations
    are points."""
    import json

    from mvkp_jax.analysis import time_to_accuracy

    rows = [{"step": 1, "stage": "descriptor", "time": 1000.0, "loss": 1.0},
            {"step": 10, "stage": "pose", "time": 1120.0, "loss": 70.0},
            {"step": 10, "stage": "pose", "time": 1180.0, "val_acc_pi_6": 0.25},
            {"step": 20, "stage": "pose", "time": 1300.0, "val_acc_pi_6": 0.5}]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    minutes, acc = time_to_accuracy.accuracy_curve(tmp_path)
    np.testing.assert_allclose(minutes, [3.0, 5.0])
    np.testing.assert_allclose(acc, [0.25, 0.5])
    out = time_to_accuracy.plot([tmp_path], ["run"], tmp_path / "t.png")
    assert out.stat().st_size > 0
    (tmp_path / "metrics.jsonl").write_text(json.dumps(rows[0]) + "\n")
    with pytest.raises(ValueError, match="no pose evaluation"):
        time_to_accuracy.accuracy_curve(tmp_path)


def test_oracle_maps_share_each_map_with_its_mirror_copy():
    """Keypoints 0 and 1 are mirror copies, 2 lies on the plane. Both of a pair visible: each
    gets the mean of the two Gaussians; one visible: both get its Gaussian; the plane point
    keeps its own map."""
    kp = np.array([[[4.5, 8.5], [12.5, 8.5], [8.5, 4.5]]] * 2)
    visible = np.array([[True, True, True], [False, True, False]])
    plain = input_probe.oracle_maps(kp, np.ones((2, 3), bool), size=5, views=1)
    shared = input_probe.oracle_maps(kp, visible, size=5, views=1,
                                     partners=np.array([1, 0, 2]))
    mean = 0.5 * (plain[0, ..., 0] + plain[0, ..., 1])
    np.testing.assert_allclose(shared[0, ..., 0], mean, atol=1e-7)
    np.testing.assert_allclose(shared[0, ..., 1], mean, atol=1e-7)
    np.testing.assert_allclose(shared[0, ..., 2], plain[0, ..., 2], atol=1e-7)
    np.testing.assert_allclose(shared[1, ..., 0], plain[1, ..., 1], atol=1e-7)
    np.testing.assert_allclose(shared[1, ..., 1], plain[1, ..., 1], atol=1e-7)
    assert not shared[1, ..., 2].any()


def test_left_right_partners_agree_with_the_keypoint_names():
    """Found from the shipped anchors' geometry; where the names say left or right, the
    partner's name is the same with the side swapped."""
    from mvkp_jax import templates
    from mvkp_jax.keypoints import CATEGORIES, get_schema, left_right_partners

    for category in CATEGORIES:
        names = get_schema(category).names
        partners = left_right_partners(templates.load_anchors(
            templates.anchors_path(category), category))
        np.testing.assert_array_equal(partners[partners], np.arange(len(names)))
        for name, partner in zip(names, partners):
            if "left" in name.split("_") or "right" in name.split("_"):
                swapped = "_".join({"left": "right", "right": "left"}.get(t, t)
                                   for t in name.split("_"))
                assert names[partner] == swapped, (category, name, names[partner])
    with pytest.raises(ValueError, match="not left-right symmetric"):
        left_right_partners(np.array([[0.0, 0.0, 0.3], [0.2, 0.0, -0.1]]))
    with pytest.raises(ValueError, match="shape"):
        left_right_partners(np.zeros((3, 2)))
