"""The shifted test splits (test_ood, test_appearance) are scored beside the in-family test
split in every report (``evaluation.shifted_split_report``)."""

import numpy as np
import pytest

from mvkp_jax import evaluation


class _Data:
    """ExperimentData stand-in: split arrays whose image [i, 0, 0, 0] is the index i."""

    def __init__(self, offsets: dict[str, list[float]]):
        self.extra, self._arrays, self.offsets = {}, {}, offsets
        rng = np.random.default_rng(0)
        for name, off in offsets.items():
            n = len(off)
            images = np.zeros((n, 4, 4, 3), np.float32)
            images[:, 0, 0, 0] = np.arange(n)
            angles = np.stack([rng.uniform(0, 360, n), np.zeros(n), np.zeros(n)], -1)
            self.extra[name] = object()
            self._arrays[name] = {"image": images, "angles": angles}

    def split_arrays(self, name):
        return self._arrays[name]


def test_shifted_splits_scored_beside_test(tmp_path):
    # Pure azimuth offsets at zero elevation and tilt: the geodesic error is the offset.
    data = _Data({"test_ood": [10.0, 20.0, 40.0, 50.0], "test_appearance": [5.0, 5.0, 100.0]})

    def predict_for(name):
        def predict(images):
            idx = images[:, 0, 0, 0].astype(int)
            pred = data.split_arrays(name)["angles"][idx].copy()
            pred[:, 0] += np.asarray(data.offsets[name])[idx]
            return pred, np.full(len(idx), 0.5)
        return predict

    calls = []

    def predict(images):  # which split: the one whose image count matches
        name = "test_ood" if len(images) == 4 else "test_appearance"
        calls.append(name)
        return predict_for(name)(images)

    test_metrics = {"acc_pi_6": 0.8, "med_err": 5.0, "n": 10}
    scored, markdown = evaluation.shifted_split_report(data, predict, test_metrics, tmp_path)
    assert sorted(calls) == ["test_appearance", "test_ood"]
    ood, app = scored["test_ood"], scored["test_appearance"]
    assert ood["n"] == 4 and ood["med_err"] == pytest.approx(30.0, abs=1e-6)
    assert ood["acc_pi_6"] == pytest.approx(0.5) and ood["acc_pi_6_ratio"] == pytest.approx(0.625)
    assert app["med_err"] == pytest.approx(5.0, abs=1e-6)
    assert app["acc_pi_6"] == pytest.approx(2 / 3)
    assert "| test (in-family) | 10 | 5.00 | 0.800 | 1 |" in markdown
    assert "| test_ood | 4 | 30.00 | 0.500 | 0.625 |" in markdown
    saved = dict(np.load(tmp_path / "test_ood_predictions.npz"))
    np.testing.assert_allclose(saved["error_deg"], [10, 20, 40, 50], atol=1e-6)


def test_no_shifted_splits_no_section(tmp_path):
    class Plain:
        pass

    assert evaluation.shifted_split_report(Plain(), None, {"acc_pi_6": 0.5}, tmp_path) == ({}, "")
    empty = _Data({"test_ood": []})
    assert evaluation.shifted_split_report(empty, None, {"acc_pi_6": 0.5}, tmp_path) == ({}, "")


def test_shifted_splits_scored_up_to_symmetry_where_known(tmp_path):
    data = _Data({"test_ood": [90.0, 100.0, 95.0, 10.0]})
    data._arrays["test_ood"]["instance"] = np.array([7, 7, 3, 5])
    orders_of = {7: 4, 3: 2, 5: 1}

    def predict(images):
        idx = images[:, 0, 0, 0].astype(int)
        pred = data.split_arrays("test_ood")["angles"][idx].copy()
        pred[:, 0] += np.asarray(data.offsets["test_ood"])[idx]
        return pred, np.full(len(idx), 0.5)

    test_metrics = {"acc_pi_6": 0.8, "med_err": 5.0, "n": 10,
                    "symmetry_aware": {"acc_pi_6": 0.9, "symmetric_fraction": 0.1}}
    scored, markdown = evaluation.shifted_split_report(
        data, predict, test_metrics, tmp_path,
        symmetry_orders=lambda ids: np.array([orders_of[int(i)] for i in ids]))
    ood = scored["test_ood"]
    assert ood["acc_pi_6"] == pytest.approx(0.25)  # plain: only the 10 degree error
    sym = ood["symmetry_aware"]
    assert sym["acc_pi_6"] == pytest.approx(0.75)  # 0, 10, 85, 10 up to symmetry
    assert sym["acc_pi_6_ratio"] == pytest.approx(0.75 / 0.9)
    assert "| test_ood | 4 | 92.50 | 0.250 | 0.312 | 0.750 | 0.750 | 0.833 |" in markdown
    saved = dict(np.load(tmp_path / "test_ood_predictions.npz"))
    np.testing.assert_array_equal(saved["symmetry_order"], [4, 4, 2, 1])
    np.testing.assert_allclose(saved["symmetric_error_deg"], [0, 10, 85, 10], atol=1e-6)
