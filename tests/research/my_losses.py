"""A research loss that lives outside the package, as a user would write one: it composes the
public helpers of ``mvkp_jax.losses.contrastive`` (tests load it by import path)."""

import jax
import jax.numpy as jnp

from mvkp_jax.losses.contrastive import (
    check_inputs,
    exclusion_radius,
    far_cells,
    sample_points,
    squared_distances,
)


def nearest_far_hinge(desc1, desc2, points1, points2, valid, key, *, stride, margin=0.5):
    """Positive distance plus a hinge on the nearest descriptor outside the exclusion radius."""
    del key
    check_inputs(desc1, desc2, points1, points2, valid)
    b, h, w, d = desc2.shape
    f1, f2 = sample_points(desc1, points1, stride), sample_points(desc2, points2, stride)
    far = far_cells(points2, stride, h, w, exclusion_radius(h, w))
    dist = squared_distances(f1, desc2.reshape(b, h * w, d))
    hardest = jnp.where(far, dist, jnp.inf).min(-1)
    per_point = ((f1 - f2) ** 2).sum(-1) + jax.nn.relu(margin - jnp.sqrt(hardest + 1e-12)) ** 2
    n = jnp.maximum(valid.sum(), 1)
    return jnp.where(valid, per_point, 0.0).sum() / n, {"hardest": hardest.mean()}


def halved_cross_entropy(logits, angles, bins, *, scale=0.5):
    """A pose loss of the ``(logits, angles, bins) -> (loss, aux)`` signature."""
    from mvkp_jax.losses.pose import pose_loss

    loss, aux = pose_loss(logits, angles, bins, kind="cross_entropy")
    return scale * loss, aux


def plain_sgd(learning_rate, weight_decay=0.0, **kwargs):
    """An optimiser factory ``(lr or schedule, **kw) -> optax.GradientTransformation``."""
    import optax

    del weight_decay
    return optax.sgd(learning_rate, **kwargs)


def halving_schedule(learning_rate, steps, *, every=2):
    """A schedule factory ``(lr, steps, **kw) -> optax.Schedule``: halve every ``every``."""
    import optax

    return optax.exponential_decay(learning_rate, every, 0.5, staircase=True)
