"""Every component kind chosen by name also accepts ``module.path:callable``, checked at
start-up, and the imported component trains."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mvkp_jax import losses, registry
from mvkp_jax.errors import ConfigError
from mvkp_jax.geometry import make_pose_bins
from mvkp_jax.train.optim import make_optimizer

RESEARCH = "tests.research.my_losses"


def test_import_path_optimizer_and_schedule_train():
    tx = make_optimizer(f"{RESEARCH}:plain_sgd", 0.4, steps=10,
                        schedule=f"{RESEARCH}:halving_schedule", schedule_kwargs={"every": 2})
    params = jnp.array([3.0, -2.0])
    state = tx.init(params)
    values = []
    for _ in range(4):
        loss, grad = jax.value_and_grad(lambda p: jnp.sum(p ** 2))(params)
        updates, state = tx.update(grad, state, params)
        params = optax.apply_updates(params, updates)
        values.append(float(loss))
    # lr 0.4, 0.4, 0.2, 0.2 on p^2: p -> p (1 - 2 lr) = 0.2 p, 0.2 p, 0.6 p, 0.6 p
    want = np.array([13.0, 13.0 * 0.04, 13.0 * 0.04 ** 2, 13.0 * 0.04 ** 2 * 0.36])
    np.testing.assert_allclose(values, want, rtol=1e-5)


def test_import_path_pose_loss_trains_and_binds_its_kwargs():
    bins = make_pose_bins((36, 18, 10))
    fn = losses.get_pose_loss(f"{RESEARCH}:halved_cross_entropy", scale=0.25)
    angles = jnp.array([[40.0, 10.0, 0.0], [200.0, -20.0, 5.0]])
    logits = {"azimuth": jnp.zeros((2, 36)), "elevation": jnp.zeros((2, 18)),
              "tilt": jnp.zeros((2, 10))}
    ref, _ = losses.get_pose_loss("cross_entropy")(logits, angles, bins)
    got, _ = fn(logits, angles, bins)
    np.testing.assert_allclose(got, 0.25 * ref, rtol=1e-6)
    grad = jax.grad(lambda lg: fn(lg, angles, bins)[0])(logits)
    stepped = jax.tree.map(lambda a, g: a - 1.0 * g, logits, grad)
    assert float(fn(stepped, angles, bins)[0]) < float(got)


@pytest.mark.parametrize("name,message", [
    ("no_such_module_xyz:fn", "cannot import module"),
    (f"{RESEARCH}:missing", "has no 'missing'"),
    (f"{RESEARCH}:RESEARCH_CONSTANT", "has no"),
    ("not_registered", "valid names"),
])
def test_bad_names_fail_with_a_config_error(name, message):
    with pytest.raises(ConfigError, match=message):
        registry.resolve(name, {"a": len}, "thing")


def test_unknown_keyword_is_named():
    with pytest.raises(ConfigError, match=r"unknown hyper-parameters \['bogus'\]"):
        losses.get_loss(f"{RESEARCH}:nearest_far_hinge", bogus=1)
    with pytest.raises(ConfigError, match="bogus"):
        losses.get_pose_loss(f"{RESEARCH}:halved_cross_entropy", bogus=1)
