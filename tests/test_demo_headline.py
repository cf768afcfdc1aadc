"""The demo's headline: the result beside the chance level and the stage-1 quality."""

import numpy as np

from mvkp_jax.analysis.headline import headline


def test_headline_prints_result_chance_and_stage1_quality():
    report = {"per_class": {"chair": {"n": 120, "med_err": 24.25, "acc_pi_6": 0.5833}}}
    descriptors = {"pck_8": {"value": 0.3125, "low": 0.30, "high": 0.325},
                   "keypoint_identity": {"value": 0.45}}
    angles = np.array([[10.0, 5.0, 0.0], [200.0, 20.0, -3.0]])
    text = headline("chair", report, descriptors, angles)
    assert "MedErr 24.2 deg (chance 90)" in text
    assert "Acc_pi/6 0.583 (chance 0.167" in text
    assert "PCK@8px 0.312 [0.300, 0.325]" in text
    assert "keypoint identity 0.450" in text
