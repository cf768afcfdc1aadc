"""Loss functions chosen by name: correspondence losses (``LOSSES``) and pose losses.

``get_loss("contrastive", margin=1.0)`` returns the function with its hyper-parameters bound;
the train step takes any function with the signature documented in ``losses.contrastive``,
registered or not.
"""

from __future__ import annotations

import functools
import inspect
from typing import Callable

from mvkp_jax.losses.contrastive import (
    contrastive_loss,
    contrastive_paper_loss,
    infonce_loss,
    triplet_hardest_loss,
)
from mvkp_jax.losses.pose import POSE_LOSS_KINDS, POSE_LOSSES, get_pose_loss, pose_loss

LossFn = Callable[..., tuple]

LOSSES: dict[str, LossFn] = {
    "contrastive": contrastive_loss,
    "contrastive_paper": contrastive_paper_loss,
    "triplet_hardest": triplet_hardest_loss,
    "infonce": infonce_loss,
}


def get_loss(name: str, **kwargs) -> LossFn:
    """The correspondence loss ``name`` with keyword hyper-parameters (e.g. stride) bound.

    Raises:
      ValueError: unknown name (the message lists the valid ones) or a keyword the loss does
        not take (the message lists the ones it does).
    """
    if name not in LOSSES:
        raise ValueError(f"unknown loss {name!r}; valid: {sorted(LOSSES)}")
    fn = LOSSES[name]
    accepted = [p.name for p in inspect.signature(fn).parameters.values()
                if p.kind is inspect.Parameter.KEYWORD_ONLY]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"loss {name!r} got unknown hyper-parameters {unknown}; "
                         f"valid: {accepted}")
    return functools.partial(fn, **kwargs)


__all__ = [
    "LOSSES",
    "POSE_LOSSES",
    "POSE_LOSS_KINDS",
    "contrastive_loss",
    "contrastive_paper_loss",
    "get_loss",
    "get_pose_loss",
    "infonce_loss",
    "pose_loss",
    "triplet_hardest_loss",
]
