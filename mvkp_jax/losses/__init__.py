"""Loss functions chosen by name: correspondence losses (``LOSSES``) and pose losses.

``get_loss("contrastive", margin=1.0)`` returns the function with its hyper-parameters bound;
the train step takes any function with the signature documented in ``losses.contrastive``,
registered or given by import path (``get_loss("mypkg.mylosses:my_loss")``). Each loss's
default hyper-parameters are its keyword defaults (``loss_defaults``); the experiment config
holds one section of overrides per loss (``descriptor.loss_kwargs.<name>``).

Helpers a new correspondence loss usually needs are public in ``losses.contrastive``:
``sample_points`` (descriptors at pixel points), ``far_cells`` / ``exclusion_radius`` (the
whole-map negatives outside the true match's neighbourhood), ``nearest_cells``,
``squared_distances``, ``safe_norm``, ``random_order`` / ``derangement`` and ``check_inputs``.
"""

from __future__ import annotations

from typing import Any, Callable

from mvkp_jax import registry

from mvkp_jax.losses.contrastive import (
    contrastive_loss,
    contrastive_paper_loss,
    infonce_loss,
    triplet_hardest_loss,
)
from mvkp_jax.losses.pose import (
    POSE_LOSS_KINDS,
    POSE_LOSSES,
    config_pose_loss,
    get_pose_loss,
    pose_loss,
)

# (desc1, desc2, points1, points2, valid, key, *, stride) -> (loss, aux)
CorrespondenceLossFn = Callable[..., tuple]

LOSSES: dict[str, CorrespondenceLossFn] = {
    "contrastive": contrastive_loss,
    "contrastive_paper": contrastive_paper_loss,
    "triplet_hardest": triplet_hardest_loss,
    "infonce": infonce_loss,
}


def get_loss(name: str, **kwargs) -> CorrespondenceLossFn:
    """The correspondence loss ``name`` (registry name or ``module:callable``) with keyword
    hyper-parameters bound.

    Raises:
      ValueError: unknown name (the message lists the valid ones), an import path that does
        not resolve, or a keyword the loss does not take (the message lists the ones it does).
    """
    fn = registry.resolve(name, LOSSES, "loss")
    return registry.bind(fn, kwargs, kind="loss", name=name)


def loss_defaults(name: str) -> dict[str, Any]:
    """The keyword defaults of loss ``name`` except ``stride`` (set by the encoder)."""
    fn = registry.resolve(name, LOSSES, "loss")
    return {k: v for k, v in registry.keyword_defaults(fn).items() if k != "stride"}


def loss_kwargs_from_config(descriptor_config) -> dict[str, Any]:
    """The overrides in ``descriptor.loss_kwargs.<short name of descriptor.loss>`` (or none)."""
    section = descriptor_config.loss_kwargs.get(registry.short_name(descriptor_config.loss))
    return {} if section is None else {k: v for k, v in dict(section).items() if v is not None}


__all__ = [
    "LOSSES",
    "POSE_LOSSES",
    "POSE_LOSS_KINDS",
    "contrastive_loss",
    "config_pose_loss",
    "contrastive_paper_loss",
    "get_loss",
    "loss_defaults",
    "loss_kwargs_from_config",
    "get_pose_loss",
    "infonce_loss",
    "pose_loss",
    "triplet_hardest_loss",
]
