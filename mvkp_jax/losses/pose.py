"""Viewpoint classification losses for the pose network (docs/method.md section 2, pose loss).

Geometry-aware soft labels (Render-for-CNN): per head,
``loss = -sum_k w_k log p[(gt + k) mod n]`` with ``w_k = scale * exp(-|k| / sigma)`` for
``|k| <= bandwidth``. Circular bins wrap around; for linear (clipped) bins an offset that would
leave [0, n) is dropped, not wrapped (an elevation of -45 has no neighbour at +44). The three
head losses are batch means, combined as ``sum_h weights[h] * L_h``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp

from mvkp_jax import registry
from mvkp_jax.decoding import HEADS, encode_angles
from mvkp_jax.geometry import AngleBins, PoseBins

DEFAULT_WEIGHTS = (1.0, 0.5, 0.5)  # azimuth, elevation, tilt: ``pose_loss``'s head weights


@dataclasses.dataclass(frozen=True)
class SoftLabel:
    """Soft-label kernel of one head: offsets -bandwidth..bandwidth, exp(-|k|/sigma) * scale."""

    bandwidth: int
    sigma: float = 1.0
    scale: float = 1.0

    def weights(self) -> tuple[jax.Array, jax.Array]:
        """Offsets (2 * bandwidth + 1,) int32 and their weights (float32)."""
        k = jnp.arange(-self.bandwidth, self.bandwidth + 1)
        return k, self.scale * jnp.exp(-jnp.abs(k) / self.sigma)


# (azimuth, elevation, tilt) kernels per kind.
POSE_LOSS_KINDS: dict[str, tuple[SoftLabel, SoftLabel, SoftLabel]] = {
    # Render-for-CNN: bandwidth 15 / sigma 5 (azimuth), 5 / 3 (elevation, tilt), unnormalised.
    "render_for_cnn": (SoftLabel(15, 5.0), SoftLabel(5, 3.0), SoftLabel(5, 3.0)),
    # The authors' code: offsets -2..2, sigma 3, weights divided by 5.
    "authors": (SoftLabel(2, 3.0, 0.2),) * 3,
    "cross_entropy": (SoftLabel(0),) * 3,
}


def soft_label_nll(logits: jax.Array, target: jax.Array, bins: AngleBins,
                   kernel: SoftLabel) -> jax.Array:
    """Per-sample soft-label loss of one head: logits (B, n), target (B,) int -> (B,)."""
    log_p = jax.nn.log_softmax(logits, axis=-1)
    offsets, w = kernel.weights()
    idx = target[:, None] + offsets[None, :]
    if bins.circular:
        keep = jnp.ones(idx.shape, bool)
        idx = jnp.mod(idx, bins.num_bins)
    else:
        keep = (idx >= 0) & (idx < bins.num_bins)
        idx = jnp.clip(idx, 0, bins.num_bins - 1)
    picked = jnp.take_along_axis(log_p, idx, axis=-1)
    return -jnp.where(keep, w[None, :] * picked, 0.0).sum(-1)


def pose_loss(logits: Mapping[str, jax.Array], angles: jax.Array, bins: PoseBins, *,
              kind: str, weights: Sequence[float] = DEFAULT_WEIGHTS
              ) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Weighted sum of the three heads' soft-label losses.

    Args:
      logits: {"azimuth": (B, n_az), "elevation": (B, n_el), "tilt": (B, n_tilt)}.
      angles: (B, 3) ground-truth degrees (azimuth, elevation, tilt), binned with
        ``decoding.encode_angles`` (identical to ``AngleBins.encode``).
      bins: the heads' binning.
      kind: a name in ``POSE_LOSS_KINDS``.
      weights: per-head weights (azimuth, elevation, tilt).
    Returns:
      scalar loss and aux {"loss_<head>", "acc_<head>"} (batch means; acc = argmax hits the
      ground-truth bin).

    Example:
      >>> loss, aux = pose_loss(net_out, batch["angles"], make_pose_bins(), kind="authors")
    """
    if kind not in POSE_LOSS_KINDS:
        raise ValueError(f"unknown pose loss kind {kind!r}; valid: {sorted(POSE_LOSS_KINDS)}")
    if len(weights) != 3:
        raise ValueError(f"weights must be (azimuth, elevation, tilt); got {weights!r}")
    targets = encode_angles(angles, bins)
    total, aux = 0.0, {}
    for i, (name, head_bins, kernel) in enumerate(zip(HEADS, bins, POSE_LOSS_KINDS[kind])):
        if name not in logits:
            raise ValueError(f"logits is missing head {name!r}; expected keys {HEADS}")
        head = logits[name]
        if head.shape != (angles.shape[0], head_bins.num_bins):
            raise ValueError(f"logits[{name!r}] must be ({angles.shape[0]}, "
                             f"{head_bins.num_bins}); got {head.shape}")
        head_loss = soft_label_nll(head, targets[:, i], head_bins, kernel).mean()
        total = total + weights[i] * head_loss
        aux[f"loss_{name}"] = head_loss
        aux[f"acc_{name}"] = (jnp.argmax(head, -1) == targets[:, i]).mean()
    return total, aux


PoseLossFn = Callable[..., tuple[jax.Array, dict[str, jax.Array]]]
POSE_LOSSES: dict[str, PoseLossFn] = {
    name: functools.partial(pose_loss, kind=name) for name in POSE_LOSS_KINDS
}


def get_pose_loss(name: str, **kwargs) -> PoseLossFn:
    """``(logits, angles, bins) -> (loss, aux)`` for a registered kind or a ``module:callable``
    with that signature, ``kwargs`` (e.g. weights) bound.

    Raises:
      ValueError: unknown name (the message lists the valid ones) or keyword.
    """
    fn = registry.resolve(name, POSE_LOSSES, "pose loss")
    if isinstance(fn, functools.partial):  # registry kinds: check against pose_loss itself
        if set(kwargs) - {"weights"}:
            raise ValueError(f"pose loss {name!r} got unknown hyper-parameters "
                             f"{sorted(set(kwargs) - {'weights'})}; valid: ['weights']")
        return functools.partial(fn, **kwargs)
    return registry.bind(fn, kwargs, kind="pose loss", name=name)


def config_pose_loss(name: str, weights: Sequence[float]) -> PoseLossFn:
    """``get_pose_loss(name, weights=weights)`` for a config's ``pose.loss`` and
    ``pose.loss_weights``; an import-path loss that takes no ``weights`` is built without
    them (weights other than ``DEFAULT_WEIGHTS`` are then a ``ConfigError``)."""
    from mvkp_jax.errors import ConfigError

    weights = tuple(float(w) for w in weights)
    if registry.is_import_path(name):
        accepted = registry.accepted_keywords(registry.resolve(name, POSE_LOSSES, "pose loss"))
        if accepted is not None and "weights" not in accepted:
            if weights != DEFAULT_WEIGHTS:
                raise ConfigError(f"pose loss {name!r} takes no weights: leave "
                                  f"pose.loss_weights at {DEFAULT_WEIGHTS}; got {weights}")
            return get_pose_loss(name)
    return get_pose_loss(name, weights=weights)
