"""Optimisers and learning-rate schedules chosen by name from the config."""

from __future__ import annotations

from typing import Any, Callable, Mapping

import optax

from mvkp_jax import registry

OPTIMIZERS: dict[str, Callable[..., optax.GradientTransformation]] = {
    "adam": lambda lr, weight_decay=0.0, **kw: (
        optax.chain(optax.add_decayed_weights(weight_decay), optax.adam(lr, **kw))
        if weight_decay else optax.adam(lr, **kw)),
    "adamw": lambda lr, weight_decay=1e-4, **kw: optax.adamw(lr, weight_decay=weight_decay, **kw),
    "sgd": lambda lr, weight_decay=0.0, momentum=0.9, **kw: optax.chain(
        optax.add_decayed_weights(weight_decay), optax.sgd(lr, momentum=momentum, **kw)),
    "lamb": lambda lr, weight_decay=0.0, **kw: optax.lamb(lr, weight_decay=weight_decay, **kw),
}


# The keyword arguments of the built-in schedules, at their no-op values: "cosine" reads
# warmup (steps of a linear ramp from 0), "step" reads every and factor; each ignores the rest.
# The default config holds all of them, since a command line can set only existing fields.
SCHEDULE_KWARGS = {"warmup": 0, "every": 0, "factor": 0.1}


def _step_schedule(lr: float, steps: int, *, every: int = 0, factor: float = 0.1, **_):
    """The authors' schedule: lr x ``factor`` every ``every`` steps (never when 0)."""
    if every <= 0:
        return optax.constant_schedule(lr)
    boundaries = {int(k * every): factor for k in range(1, max(1, steps // every) + 1)}
    return optax.piecewise_constant_schedule(lr, boundaries)


SCHEDULES: dict[str, Callable[..., optax.Schedule]] = {
    "constant": lambda lr, steps, **_: optax.constant_schedule(lr),
    "step": _step_schedule,
    "cosine": lambda lr, steps, warmup=0, **_: (
        optax.warmup_cosine_decay_schedule(0.0, lr, warmup, max(steps, warmup + 1), lr * 0.01)
        if warmup > 0 else optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.01)),
}


def make_optimizer(name: str, learning_rate: float, *, steps: int, schedule: str = "constant",
                   schedule_kwargs: Mapping[str, Any] | None = None,
                   clip_norm: float | None = None, **kwargs) -> optax.GradientTransformation:
    """Build ``name`` (see ``OPTIMIZERS``) with a ``schedule`` (see ``SCHEDULES``).

    Either may also be an import path ``module:callable``: an optimiser factory
    ``(learning_rate_or_schedule, **kwargs) -> optax.GradientTransformation`` or a schedule
    factory ``(learning_rate, steps, **schedule_kwargs) -> optax.Schedule``.

    Example:
      >>> tx = make_optimizer("adam", 1e-3, steps=1000, schedule="cosine")
    """
    if not learning_rate > 0:
        raise ValueError(f"learning_rate must be > 0, got {learning_rate}")
    make_schedule = registry.resolve(schedule, SCHEDULES, "schedule")
    lr = make_schedule(learning_rate, steps, **dict(schedule_kwargs or {}))
    tx = registry.resolve(name, OPTIMIZERS, "optimizer")(lr, **kwargs)
    if clip_norm:
        tx = optax.chain(optax.clip_by_global_norm(clip_norm), tx)
    return tx
