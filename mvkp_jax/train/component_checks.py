"""Components chosen by name (losses, pose losses, optimisers, schedules) tried once on tiny
inputs before any data is made, so that a component given by import path with the wrong
signature stops the run in one line, not in a JAX traceback after data generation.

Each check first binds the arguments the training code passes (``inspect.signature``), which
names the expected signature, then calls the component on a tiny synthetic batch and checks
what it returns. Shapes are the training code's: descriptor maps (B, h, w, d), points
(B, P, 2), logits {"azimuth": (B, n_az), ...}, angles (B, 3).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from mvkp_jax import registry
from mvkp_jax.errors import ConfigError

CONTRASTIVE_SIGNATURE = "(desc1, desc2, points1, points2, valid, key, *, stride) -> (loss, aux)"
POSE_SIGNATURE = "(logits, angles, bins) -> (loss, aux)"
OPTIMIZER_SIGNATURE = "(learning_rate_or_schedule, **kwargs) -> optax.GradientTransformation"
SCHEDULE_SIGNATURE = "(learning_rate, steps, **schedule_kwargs) -> optax.Schedule"
_B, _P, _CELLS, _DIM = 2, 3, 4, 8  # the tiny batch: 2 pairs, 3 points, 4x4 cells of 8 dims


def _signature(fn: Callable) -> str:
    try:
        return str(inspect.signature(fn))
    except (TypeError, ValueError):
        return "an unknown signature"


def _bind(fn: Callable, what: str, expected: str, *args, **kwargs) -> None:
    """Raise ``ConfigError`` when ``fn`` cannot take ``args`` and ``kwargs``."""
    try:
        inspect.signature(fn).bind(*args, **kwargs)
    except TypeError as err:
        raise ConfigError(f"{what}: expected signature {expected}, got {_signature(fn)} "
                          f"({err})") from None
    except ValueError:  # a builtin without a signature: the call below decides
        pass


def _call(what: str, expected: str, fn: Callable, *args, **kwargs) -> Any:
    try:
        return fn(*args, **kwargs)
    except ConfigError:
        raise
    except Exception as err:  # any failure of a user's component on valid inputs
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ConfigError(f"{what} fails on a tiny batch ({type(err).__name__}: {first}); "
                          f"expected signature {expected}") from None


def _check_loss_output(what: str, expected: str, out: Any) -> None:
    ok = (isinstance(out, tuple) and len(out) == 2 and np.ndim(out[0]) == 0
          and isinstance(out[1], Mapping))
    if not ok:
        got = (f"a tuple of {len(out)}" if isinstance(out, tuple) else type(out).__name__)
        raise ConfigError(f"{what} returned {got}; expected {expected} (a scalar loss and a "
                          "dict of scalar diagnostics)")


def check_contrastive_loss(fn: Callable, name: str, *, stride: int = 4) -> None:
    """Try the descriptor loss ``fn`` (hyper-parameters bound) on a tiny pair batch."""
    what = f"descriptor.loss {name!r}"
    rng = np.random.default_rng(0)
    desc = rng.normal(size=(2, _B, _CELLS, _CELLS, _DIM)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=-1, keepdims=True)
    points = rng.uniform(1, _CELLS * stride - 1, size=(2, _B, _P, 2)).astype(np.float32)
    args = (jnp.asarray(desc[0]), jnp.asarray(desc[1]), jnp.asarray(points[0]),
            jnp.asarray(points[1]), jnp.ones((_B, _P), bool), jax.random.key(0))
    _bind(fn, what, CONTRASTIVE_SIGNATURE, *args, stride=stride)
    _check_loss_output(what, CONTRASTIVE_SIGNATURE,
                       _call(what, CONTRASTIVE_SIGNATURE, fn, *args, stride=stride))


def check_pose_loss(fn: Callable, name: str, bins) -> None:
    """Try the pose loss ``fn`` (kwargs bound) on zero logits of ``bins`` (a ``PoseBins``)."""
    what = f"pose.loss {name!r}"
    logits = {head: jnp.zeros((_B, b.num_bins))
              for head, b in zip(("azimuth", "elevation", "tilt"), bins)}
    angles = jnp.asarray([[30.0, 10.0, 0.0], [200.0, -5.0, 3.0]])
    _bind(fn, what, POSE_SIGNATURE, logits, angles, bins)
    _check_loss_output(what, POSE_SIGNATURE, _call(what, POSE_SIGNATURE, fn, logits, angles,
                                                   bins))


def check_optimizer(section: ml_collections.ConfigDict, name: str, *, steps: int) -> None:
    """Build ``section``'s optimiser and schedule as training does, then take one update of
    a tiny parameter pytree."""
    from mvkp_jax.train import optim

    schedule_kwargs = dict(section.get("schedule_kwargs") or {})
    for kind, value, known, expected, args in (
            ("optimizer", str(section.optimizer), optim.OPTIMIZERS, OPTIMIZER_SIGNATURE,
             (1e-3,)),
            ("schedule", str(section.schedule), optim.SCHEDULES, SCHEDULE_SIGNATURE,
             (1e-3, steps))):
        fn = registry.resolve(value, known, f"{name}.{kind}")
        if kind == "schedule" and registry.is_import_path(value):
            accepted = registry.accepted_keywords(fn)
            kwargs = {k: v for k, v in schedule_kwargs.items()
                      if accepted is None or k in accepted}
            _bind(fn, f"{name}.{kind} {value!r}", expected, *args, **kwargs)
        elif registry.is_import_path(value):
            _bind(fn, f"{name}.{kind} {value!r}", expected, *args)
    what = f"{name}.optimizer {section.optimizer!r} with {name}.schedule {section.schedule!r}"
    params = {"w": jnp.ones((3,))}

    def one_update():
        tx = optim.make_optimizer(str(section.optimizer), float(section.learning_rate),
                                  steps=steps, schedule=str(section.schedule),
                                  schedule_kwargs=schedule_kwargs,
                                  weight_decay=float(section.weight_decay))
        updates, _ = tx.update(params, tx.init(params), params)
        return updates

    updates = _call(what, f"{OPTIMIZER_SIGNATURE} and {SCHEDULE_SIGNATURE}", one_update)
    if jax.tree.structure(updates) != jax.tree.structure(params):
        raise ConfigError(f"{what}: its update has another structure than the parameters; "
                          f"expected {OPTIMIZER_SIGNATURE}")


def component_problems(config: ml_collections.ConfigDict) -> list[str]:
    """One message per component of ``config`` that does not resolve or bind its
    hyper-parameters; a component given by import path is also tried on a tiny batch (the
    built-in ones are tested)."""
    from mvkp_jax import losses
    from mvkp_jax.model_config import pose_bins

    problems = []

    def attempt(check: Callable[[], None], field: str) -> None:
        try:
            check()
        except ValueError as err:  # ConfigError, or a built-in's own check of its values
            problems.append(str(err) if field in str(err) else f"{field}: {err}")

    def descriptor_loss():
        fn = losses.get_loss(config.descriptor.loss,
                             **losses.loss_kwargs_from_config(config.descriptor))
        if registry.is_import_path(str(config.descriptor.loss)):
            check_contrastive_loss(fn, str(config.descriptor.loss))

    def pose_loss():
        fn = losses.config_pose_loss(config.pose.loss, config.pose.loss_weights)
        if registry.is_import_path(str(config.pose.loss)):
            check_pose_loss(fn, str(config.pose.loss), pose_bins(config))

    def optimizer(section: str, steps: int):
        c = config[section]
        names = (str(c.optimizer), str(c.schedule))
        if any(registry.is_import_path(n) for n in names):
            check_optimizer(c, section, steps=steps)
        else:  # names only: the built-ins are tested
            from mvkp_jax.train import optim
            registry.resolve(names[0], optim.OPTIMIZERS, f"{section}.optimizer")
            registry.resolve(names[1], optim.SCHEDULES, f"{section}.schedule")

    if config.method == "method":
        attempt(descriptor_loss, "descriptor.loss")
        attempt(lambda: optimizer("descriptor", int(config.descriptor.steps)), "descriptor")
    attempt(pose_loss, "pose.loss")
    attempt(lambda: optimizer("pose", int(config.pose.steps)), "pose")
    return problems
