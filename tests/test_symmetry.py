"""Rotational symmetry about the up axis (``shapes.symmetry``) and scoring up to it
(``metrics.symmetric_pose_errors_deg``, ``scoring.symmetry_aware_scores``)."""

import numpy as np
import pytest
import trimesh

from mvkp_jax import geometry, report, scoring
from mvkp_jax.metrics import pose_errors_deg, symmetric_pose_errors_deg
from mvkp_jax.shapes import chair, get_family, symmetry, template_instance


def _order(mesh):
    return symmetry.azimuth_symmetry_order(mesh)


def test_orders_of_simple_solids():
    # Hand-derived: a square footprint turns onto itself by a quarter turn, a rectangle by a
    # half turn, a cylinder about y by any turn; a box with a bump on one side by none.
    assert _order(trimesh.creation.box(extents=(0.5, 0.3, 0.5))) == 4
    assert _order(trimesh.creation.box(extents=(0.6, 0.3, 0.4))) == 2
    cylinder = trimesh.creation.cylinder(radius=0.3, height=0.4, sections=128)
    cylinder.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    assert _order(cylinder) == symmetry.CONTINUOUS
    bump = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    bump.apply_translation([0.3, 0.0, 0.0])
    assert _order(trimesh.util.concatenate([trimesh.creation.box(extents=(0.5, 0.3, 0.5)),
                                            bump])) == 1
    # About another axis: the cylinder lying along z is only 2-fold about y.
    lying = trimesh.creation.cylinder(radius=0.2, height=0.8, sections=64)
    assert _order(lying) == 2


def _stool(**overrides):
    rng = np.random.default_rng(0)
    while True:
        p = chair.sample_params(rng, held_out=True)
        if p["style"] == "stool":
            break
    p.update(overrides)
    return chair.build(p)


def test_procedural_models_have_the_symmetry_their_parts_give():
    assert _order(template_instance("chair").mesh) == 1  # a back: one front
    backless = dict(has_back=False, seat_shape="square")
    assert _order(_stool(**backless, stretchers=False).mesh) == 4
    # The H-stretcher joins the two side pairs of legs: a half turn keeps it, a quarter not.
    assert _order(_stool(**backless, stretchers=True).mesh) == 2
    assert _order(_stool(has_back=True, seat_shape="square", stretchers=False).mesh) == 1


def test_instance_orders_map_images_to_their_models():
    family = get_family("chair")
    rng = np.random.default_rng(1)
    params = [family.sample_params(rng, False) for _ in range(3)]
    params[1] = _stool(has_back=False, seat_shape="square", stretchers=False).params
    orders = symmetry.instance_symmetry_orders("chair", params, np.array([1, 0, 1, 2]))
    assert orders[0] == orders[2] == 4
    assert orders.tolist() == [4, _order(family.build(params[0]).mesh), 4,
                               _order(family.build(params[2]).mesh)]
    with pytest.raises(ValueError, match="instance ids"):
        symmetry.instance_symmetry_orders("chair", params, np.array([3]))


def test_a_turn_about_the_up_axis_shifts_the_azimuth():
    # The identity the offsets rest on: R(a, e, t) Rz(phi) = R(a - phi, e, t).
    a, e, t, phi = 40.0, 25.0, -10.0, 90.0
    turned = geometry.rotation_matrix(a, e, t) @ geometry.rot_z(np.deg2rad(phi))
    np.testing.assert_allclose(turned, geometry.rotation_matrix(a - phi, e, t), atol=1e-12)
    np.testing.assert_allclose(geometry.azimuth_symmetry_offsets(4), [0, 90, 180, 270])
    assert geometry.azimuth_symmetry_offsets(1).tolist() == [0.0]
    assert len(geometry.azimuth_symmetry_offsets(0)) == 360
    with pytest.raises(ValueError, match=">= 0"):
        geometry.azimuth_symmetry_offsets(-1)


def test_symmetric_errors_against_hand_derived_values():
    # Pure azimuth offsets at zero elevation and tilt: the geodesic error is the offset.
    gt = np.array([[30.0, 0, 0]] * 6)
    pred = gt + np.array([[90.0, 0, 0], [100, 0, 0], [90, 0, 0], [180, 0, 0], [137, 0, 0],
                          [90, 0, 0]])
    orders = np.array([4, 4, 2, 2, 0, 1])
    np.testing.assert_allclose(symmetric_pose_errors_deg(pred, gt, orders),
                               [0, 10, 90, 0, 0, 90], atol=1e-6)


def test_symmetric_errors_never_exceed_plain_and_order_1_is_plain():
    rng = np.random.default_rng(2)
    pred = np.stack([rng.uniform(0, 360, 50), rng.uniform(-40, 40, 50),
                     rng.uniform(-20, 20, 50)], -1)
    gt = np.stack([rng.uniform(0, 360, 50), rng.uniform(-40, 40, 50),
                   rng.uniform(-20, 20, 50)], -1)
    plain = pose_errors_deg(pred, gt)
    np.testing.assert_array_equal(symmetric_pose_errors_deg(pred, gt, np.ones(50, int)), plain)
    for order in (0, 2, 4):
        sym = symmetric_pose_errors_deg(pred, gt, np.full(50, order))
        assert np.all(sym <= plain + 1e-9)
        # Independent reference: the minimum over the label's turned copies, one by one.
        ref = np.min([pose_errors_deg(pred, gt + [off, 0, 0])
                      for off in geometry.azimuth_symmetry_offsets(order)], axis=0)
        np.testing.assert_allclose(sym, ref, atol=1e-9)
    with pytest.raises(ValueError, match="symmetry_orders"):
        symmetric_pose_errors_deg(pred, gt, np.ones(49, int))


def test_symmetry_aware_scores_and_their_markdown():
    gt = np.zeros((4, 3))
    pred = np.array([[90.0, 0, 0], [100, 0, 0], [95, 0, 0], [10, 0, 0]])
    errors, m = scoring.symmetry_aware_scores({"predicted": pred, "true": gt},
                                              np.array([4, 4, 2, 1]))
    np.testing.assert_allclose(errors, [0, 10, 85, 10], atol=1e-6)
    assert m["acc_pi_6"] == pytest.approx(0.75) and m["med_err"] == pytest.approx(10, abs=1e-6)
    assert m["symmetric_fraction"] == pytest.approx(0.75)
    assert m["by_order"] == {"1": 1, "2": 1, "4": 2}
    line = report.symmetry_markdown("test_ood", m)
    assert "75.0% of `test_ood`" in line and "Acc_pi/6 0.750" in line
