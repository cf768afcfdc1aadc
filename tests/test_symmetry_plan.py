"""Paired comparisons of two workdirs' saved errors (``mvkp_jax.analysis.symmetry``)."""

import numpy as np
import pytest

from mvkp_jax.analysis.symmetry import SplitErrors, format_paired_table, paired_differences


def _split(plain, symmetric, seed):
    true = np.random.default_rng(seed).uniform(0, 360, (len(plain), 3))
    return SplitErrors(np.asarray(plain, float), np.asarray(symmetric, float), true)


def _runs():
    # Hand-made: in-family the two models score 0.75 and 0.5; on the held-out split 0.5 and
    # 0.25 plain; up to symmetry the second model's held-out score rises to 0.5.
    reference = {"test": _split([5, 10, 50, 20], [5, 10, 50, 20], 0),
                 "test_ood": _split([5, 90, 170, 40], [5, 90, 10, 40], 1)}
    model = {"test": _split([5, 50, 50, 20], [5, 50, 50, 20], 0),
             "test_ood": _split([5, 100, 170, 160], [5, 100, 10, 20], 1),
             "test_appearance": _split([1, 2], [1, 2], 2)}
    return model, reference


def test_paired_differences_against_hand_derived_values():
    model, reference = _runs()
    d = paired_differences(model, reference)
    assert set(d) == {"test", "test_ood"}  # the appearance split only one scored
    assert d["test"]["acc_pi_6"]["difference"] == pytest.approx(0.5 - 0.75)
    assert d["test_ood"]["acc_pi_6"]["difference"] == pytest.approx(0.25 - 0.25)
    assert d["test_ood"]["acc_pi_6_symmetry_aware"]["difference"] == pytest.approx(0.75 - 0.5)
    assert d["test_ood"]["ratio"]["difference"] == pytest.approx(0.25 / 0.5 - 0.25 / 0.75)
    assert d["test_ood"]["ratio_symmetry_aware"]["difference"] == pytest.approx(
        0.75 / 0.5 - 0.5 / 0.75)
    assert "ratio" not in d["test"]
    same = paired_differences(reference, reference)
    assert same["test_ood"]["ratio"] == {"difference": 0.0, "low": 0.0, "high": 0.0}
    table = format_paired_table("runs/ref", {"runs/model": d})
    assert "Minus runs/ref" in table and "| runs/model | test_ood | 4 | same | +0.000" in table


def test_runs_on_other_images_are_compared_unpaired():
    model, reference = _runs()
    other = dict(model, test=_split([5, 50, 50, 20, 5, 5], [5, 50, 50, 20, 5, 5], seed=9))
    d = paired_differences(other, reference)
    assert not d["test"]["paired"] and d["test_ood"]["paired"]
    assert (d["test"]["n"], d["test"]["n_reference"]) == (6, 4)
    # In-family 4/6 against 3/4; the held-out split is still paired, its ratios use both.
    assert d["test"]["acc_pi_6"]["difference"] == pytest.approx(4 / 6 - 0.75)
    assert d["test"]["acc_pi_6"]["low"] < d["test"]["acc_pi_6"]["difference"]
    assert d["test_ood"]["ratio"]["difference"] == pytest.approx(0.25 / (4 / 6) - 0.25 / 0.75)
    table = format_paired_table("runs/ref", {"runs/other": d})
    assert "| runs/other | test | 6 | other |" in table
    assert "| runs/other | test_ood | 4 | same |" in table


def test_same_angles_on_other_models_are_other_images():
    """Two generator versions can draw the same cameras for other shapes."""
    base = _split([5, 50], [5, 50], seed=3)
    models = np.array(['{"style": "standard"}', '{"style": "bench"}'])
    a = SplitErrors(base.plain, base.symmetric, base.true, models)
    b = SplitErrors(base.plain, base.symmetric, base.true, models[::-1].copy())
    assert a.same_images(a) and a.same_images(base) and not a.same_images(b)
    assert not paired_differences({"test": a}, {"test": b})["test"]["paired"]


def test_known_instances_are_resampled_as_groups():
    from mvkp_jax import bootstrap

    rng = np.random.default_rng(4)
    instances = np.repeat(np.arange(25), 8)
    plain = np.repeat(rng.choice([5.0, 90.0], 25), 8)
    worse = np.where(rng.uniform(size=200) < 0.3, 120.0, plain)
    true = rng.uniform(0, 360, (200, 3))
    model = {"test": SplitErrors(worse, worse, true, instances=instances)}
    reference = {"test": SplitErrors(plain, plain, true, instances=instances)}
    d = paired_differences(model, reference)["test"]["acc_pi_6"]
    assert d == bootstrap.paired_difference(worse, plain, groups=instances)["acc_pi_6"]
    images = paired_differences({"test": SplitErrors(worse, worse, true)},
                                {"test": SplitErrors(plain, plain, true)})["test"]["acc_pi_6"]
    assert d["difference"] == images["difference"]
    assert d["high"] - d["low"] > images["high"] - images["low"]
