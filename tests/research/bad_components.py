"""Components a user gets wrong, loaded by import path in ``test_robustness_train.py``: each
must stop a run in one line before any data is made."""

import jax.numpy as jnp


def two_argument_loss(desc1, desc2):
    """A descriptor loss missing points, validity, key and stride."""
    return jnp.mean((desc1 - desc2) ** 2), {}


def loss_without_aux(desc1, desc2, points1, points2, valid, key, *, stride):
    """Right arguments, but returns the loss alone (not (loss, aux))."""
    del points1, points2, valid, key, stride
    return jnp.mean((desc1 - desc2) ** 2)


def pose_loss_without_bins(logits, angles):
    """A pose loss that forgot the bins argument."""
    return jnp.mean(logits["azimuth"]) * jnp.mean(angles), {}
