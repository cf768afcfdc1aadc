"""Pinned generators: the same seed gives the same parameters and mesh as before.

The digests were computed with the code before the shared style helper
(``styles.StyleAxis``) replaced each family's own ``style_of`` / ``sample_params``
boilerplate; a family whose generator changes on purpose updates its digest here (and
the data generator's version, see ``mvkp_jax.data.synthetic``).
"""

import hashlib
import json

import numpy as np
import pytest

from mvkp_jax.shapes import get_family, template_instance

PINNED = {"chair": "def08fe1958ff632", "table": "52dc096ac4a9cf8f", "bed": "05bfb36ee753e654"}
TEMPLATES = {"chair": "930d6fbbabae482f", "sofa": "7b89c0277a53ca5c",
             "table": "b74d98af5e0b8433", "bed": "89bb26231392c87c"}
# Sofa parameters drawn (and rounded) before the sofa's sectional, loveseat and new arm
# styles: stored parameter sets (a data set's meta.json) must still build the same sofa.
OLD_SOFAS = [
    {"seats": 3, "seat_unit": 0.6726, "depth": 0.7832, "foot_height": 0.1451, "base_top": 0.2863,
     "cushion_thickness": 0.1681, "cushions": 1, "back_top": 0.7635, "back_thickness": 0.2251,
     "back_cushions": True, "back_cushion_thickness": 0.1099, "arm_style": "box",
     "arm_width": 0.0863, "arm_top": 0.5499, "body_color": [0.54, 0.69, 0.388, 1.0],
     "cushion_color": [0.54, 0.69, 0.388, 1.0], "foot_color": [0.429, 0.429, 0.422, 1.0],
     "foot_style": "legs", "leg_radius": 0.0187},
    {"seats": 3, "seat_unit": 0.5582, "depth": 0.9203, "foot_height": 0.0, "base_top": 0.2281,
     "cushion_thickness": 0.0861, "cushions": 3, "back_top": 0.6741, "back_thickness": 0.2114,
     "back_cushions": False, "back_cushion_thickness": 0.1025, "arm_style": "none",
     "arm_width": 0.0, "arm_top": 0.5558, "body_color": [0.518, 0.437, 0.358, 1.0],
     "cushion_color": [0.518, 0.437, 0.358, 1.0], "foot_color": [0.846, 0.846, 0.861, 1.0],
     "foot_style": "block", "leg_radius": 0.0271},
    {"seats": 3, "seat_unit": 0.6975, "depth": 0.9826, "foot_height": 0.0942, "base_top": 0.2921,
     "cushion_thickness": 0.1086, "cushions": 2, "back_top": 0.669, "back_thickness": 0.2089,
     "back_cushions": True, "back_cushion_thickness": 0.1504, "arm_style": "rolled",
     "arm_width": 0.0916, "arm_top": 0.6301, "body_color": [0.282, 0.28, 0.279, 1.0],
     "cushion_color": [0.628, 0.785, 0.401, 1.0], "foot_color": [0.785, 0.785, 0.776, 1.0],
     "foot_style": "legs", "leg_radius": 0.0281},
    {"seats": 2, "seat_unit": 0.6537, "depth": 0.8877, "foot_height": 0.0659, "base_top": 0.2202,
     "cushion_thickness": 0.1303, "cushions": 1, "back_top": 0.8405, "back_thickness": 0.2011,
     "back_cushions": False, "back_cushion_thickness": 0.0989, "arm_style": "rounded",
     "arm_width": 0.0826, "arm_top": 0.6358, "body_color": [0.456, 0.391, 0.364, 1.0],
     "cushion_color": [0.456, 0.391, 0.364, 1.0], "foot_color": [0.452, 0.244, 0.141, 1.0],
     "foot_style": "legs", "leg_radius": 0.021},
]
OLD_SOFAS.append({**OLD_SOFAS[0], "foot_style": "block"})
OLD_SOFAS_DIGEST = "c9914aa812ffd486"


def _mesh_digest(h, inst) -> None:
    for a in (inst.mesh.vertices, inst.keypoints):
        h.update(np.round(np.asarray(a, float), 9).tobytes())
    h.update(np.asarray(inst.mesh.faces, np.int64).tobytes())
    h.update(np.asarray(inst.mesh.visual.vertex_colors, np.uint8).tobytes())


def family_digest(category: str, seeds=range(12)) -> str:
    """Hash of sampled parameters, mesh (vertices, faces, colours) and keypoints over
    ``seeds`` and every ``held_out`` mode."""
    fam = get_family(category)
    h = hashlib.sha256()
    for seed in seeds:
        for held in (None, False, True):
            p = fam.sample_params(np.random.default_rng([seed, 7]), held_out=held)
            h.update(json.dumps(p, sort_keys=True).encode())
            _mesh_digest(h, fam.build(p))
    return h.hexdigest()[:16]


@pytest.mark.parametrize("category", sorted(PINNED))
def test_generator_unchanged(category):
    assert family_digest(category) == PINNED[category]


@pytest.mark.parametrize("category", sorted(TEMPLATES))
def test_template_unchanged(category):
    h = hashlib.sha256()
    _mesh_digest(h, template_instance(category))
    assert h.hexdigest()[:16] == TEMPLATES[category]


def test_old_sofa_parameters_build_the_same_sofa():
    h = hashlib.sha256()
    for p in OLD_SOFAS:
        _mesh_digest(h, get_family("sofa").build(p))
    assert h.hexdigest()[:16] == OLD_SOFAS_DIGEST
