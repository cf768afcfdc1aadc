"""The headline line of ``experiments.demo``: the result beside chance and stage 1."""

import numpy as np

from mvkp_jax.metrics import chance_metrics


def headline(category: str, report: dict, descriptors: dict, test_angles: np.ndarray) -> str:
    """The result beside what a guess scores, and the stage-1 quality it was built on."""
    m = report["per_class"][category]
    chance = chance_metrics(test_angles)
    pck, ident = descriptors["pck_8"], descriptors["keypoint_identity"]
    return (f"headline ({category}, {m['n']} held-out instances): MedErr {m['med_err']:.1f} deg "
            f"(chance {chance['med_err']:.0f}), Acc_pi/6 {m['acc_pi_6']:.3f} (chance "
            f"{chance['acc_pi_6']:.3f}: a random azimuth with the true elevation and tilt)\n"
            f"stage 1 on held-out instances: PCK@8px {pck['value']:.3f} [{pck['low']:.3f}, "
            f"{pck['high']:.3f}], keypoint identity {ident['value']:.3f}")

