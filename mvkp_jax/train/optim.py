"""Optimisers and learning-rate schedules chosen by name from the config.

A component given by import path (``module:callable``) is passed only the keyword arguments
its signature takes:

* an optimiser factory that takes no ``weight_decay`` (``optax:sgd``) gets the weight decay
  as its own transform before it, ``optax.add_decayed_weights(weight_decay)`` (L2 on the
  gradient, as the built-in "adam" and "sgd"); with ``weight_decay`` 0 nothing is added.
  Any other keyword it does not take is a ``ConfigError``;
* a schedule factory gets the ``schedule_kwargs`` it takes; one it does not take is ignored
  at its no-op value (``SCHEDULE_KWARGS``: the config always holds the built-ins' keys) and
  a ``ConfigError`` at any other value.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import optax

from mvkp_jax import registry
from mvkp_jax.config_constants import SCHEDULE_KWARGS  # noqa: F401 - re-exported
from mvkp_jax.errors import ConfigError

OPTIMIZERS: dict[str, Callable[..., optax.GradientTransformation]] = {
    "adam": lambda lr, weight_decay=0.0, **kw: (
        optax.chain(optax.add_decayed_weights(weight_decay), optax.adam(lr, **kw))
        if weight_decay else optax.adam(lr, **kw)),
    "adamw": lambda lr, weight_decay=1e-4, **kw: optax.adamw(lr, weight_decay=weight_decay, **kw),
    "sgd": lambda lr, weight_decay=0.0, momentum=0.9, **kw: optax.chain(
        optax.add_decayed_weights(weight_decay), optax.sgd(lr, momentum=momentum, **kw)),
    "lamb": lambda lr, weight_decay=0.0, **kw: optax.lamb(lr, weight_decay=weight_decay, **kw),
}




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


_ANY = object()  # a droppable keyword dropped at any value


def _accepted(fn: Callable, kwargs: Mapping[str, Any], *, kind: str, name: str,
              droppable: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the ``kwargs`` ``fn`` takes, the ``droppable`` ones it does not); any other keyword
    it does not take, or a droppable one away from its no-op value, is a ``ConfigError``."""
    accepted = registry.accepted_keywords(fn)
    if accepted is None:
        return dict(kwargs), {}
    taken = {k: v for k, v in kwargs.items() if k in accepted}
    dropped = {k: v for k, v in kwargs.items() if k not in accepted}
    bad = sorted(k for k, v in dropped.items()
                 if k not in droppable or (droppable[k] is not _ANY and v != droppable[k]))
    if bad:
        raise ConfigError(f"{kind} {name!r} takes no {bad}; valid keywords: {accepted}")
    return taken, dropped


def _schedule(name: str, learning_rate: float, steps: int,
              schedule_kwargs: Mapping[str, Any]) -> optax.Schedule:
    make = registry.resolve(name, SCHEDULES, "schedule")
    kwargs = dict(schedule_kwargs)
    if registry.is_import_path(name):
        kwargs, _ = _accepted(make, kwargs, kind="schedule", name=name,
                              droppable=SCHEDULE_KWARGS)
    return make(learning_rate, steps, **kwargs)


def _optimizer(name: str, lr: optax.ScalarOrSchedule, kwargs: Mapping[str, Any]
               ) -> optax.GradientTransformation:
    make = registry.resolve(name, OPTIMIZERS, "optimizer")
    if not registry.is_import_path(name):
        return make(lr, **kwargs)
    taken, dropped = _accepted(make, kwargs, kind="optimizer", name=name,
                               droppable={"weight_decay": _ANY})  # chained below
    tx = make(lr, **taken)
    if dropped.get("weight_decay"):
        tx = optax.chain(optax.add_decayed_weights(float(dropped["weight_decay"])), tx)
    return tx


def make_optimizer(name: str, learning_rate: float, *, steps: int, schedule: str = "constant",
                   schedule_kwargs: Mapping[str, Any] | None = None,
                   clip_norm: float | None = None, **kwargs) -> optax.GradientTransformation:
    """Build ``name`` (see ``OPTIMIZERS``) with a ``schedule`` (see ``SCHEDULES``).

    Either may also be an import path ``module:callable``: an optimiser factory
    ``(learning_rate_or_schedule, **kwargs) -> optax.GradientTransformation`` or a schedule
    factory ``(learning_rate, steps, **schedule_kwargs) -> optax.Schedule``, passed only the
    keywords it takes (module docstring: ``weight_decay`` is chained when not taken).

    Example:
      >>> tx = make_optimizer("adam", 1e-3, steps=1000, schedule="cosine")
      >>> tx = make_optimizer("optax:sgd", 0.1, steps=100, weight_decay=1e-4)  # decay chained
    """
    if not learning_rate > 0:
        raise ValueError(f"learning_rate must be > 0, got {learning_rate}")
    lr = _schedule(schedule, learning_rate, steps, dict(schedule_kwargs or {}))
    tx = _optimizer(name, lr, kwargs)
    if clip_norm:
        tx = optax.chain(optax.clip_by_global_norm(clip_norm), tx)
    return tx
