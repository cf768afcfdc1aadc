"""Paired comparisons of two workdirs' saved errors (``experiments.symmetry_plan``)."""

import numpy as np
import pytest

from experiments.symmetry_plan import SplitErrors, format_paired_table, paired_differences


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
    assert "Minus runs/ref" in table and "| runs/model | test_ood | 4 | +0.000" in table


def test_runs_on_other_images_are_refused():
    model, reference = _runs()
    other = dict(model, test=_split([5, 50, 50, 20], [5, 50, 50, 20], seed=9))
    with pytest.raises(ValueError, match="other images"):
        paired_differences(other, reference)
