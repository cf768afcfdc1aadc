"""The train state pytree and the pure, jitted train-step factory.

Models are Flax NNX modules executed functionally: ``nnx.split`` once into a static graphdef,
the trainable ``params`` and the ``rest`` (BatchNorm statistics); every step ``nnx.merge``s them
inside ``jax.jit``. The per-step PRNG key is ``fold_in(key, step)``, so a resumed run draws the
same randomness as an uninterrupted one.
"""

from __future__ import annotations

from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import optax
from flax import nnx

# loss_fn(model, batch, key) -> (loss, aux dict of scalars). The model is the merged NNX module
# (train mode is the loss function's business); BatchNorm updates it in place.
StepLossFn = Callable[[nnx.Module, dict[str, jax.Array], jax.Array], tuple[jax.Array, dict]]


@flax.struct.dataclass
class TrainState:
    step: jax.Array
    params: Any
    rest: Any
    opt_state: Any
    key: jax.Array  # raw uint32 key data (checkpointable); wrap with jax.random.wrap_key_data

    @property
    def rng(self) -> jax.Array:
        return jax.random.wrap_key_data(self.key)


def create_train_state(model: nnx.Module, tx: optax.GradientTransformation, key: jax.Array
                       ) -> tuple[nnx.GraphDef, TrainState]:
    """Split ``model`` and initialise the optimiser. ``key`` is a typed PRNG key."""
    graphdef, params, rest = nnx.split(model, nnx.Param, ...)
    state = TrainState(step=jnp.zeros((), jnp.int32), params=params, rest=rest,
                       opt_state=tx.init(params), key=jax.random.key_data(key))
    return graphdef, state


def make_train_step(*, graphdef: nnx.GraphDef, tx: optax.GradientTransformation,
                    loss_fn: StepLossFn, donate: bool = True
                    ) -> Callable[[TrainState, dict], tuple[TrainState, dict]]:
    """A jitted ``train_step(state, batch) -> (state, metrics)``.

    ``loss_fn`` is injected, so an unregistered research loss works without touching any
    registry. Metrics include the loss, the aux scalars and gradient/parameter global norms.
    """

    def train_step(state: TrainState, batch: dict) -> tuple[TrainState, dict]:
        key = jax.random.fold_in(state.rng, state.step)

        def objective(params):
            # copy=True: fresh Variables at this (grad) trace level, so BatchNorm may update.
            model = nnx.merge(graphdef, params, state.rest, copy=True)
            loss, aux = loss_fn(model, batch, key)
            _, _, new_rest = nnx.split(model, nnx.Param, ...)
            return loss, (aux, new_rest)

        (loss, (aux, new_rest)), grads = jax.value_and_grad(objective, has_aux=True)(
            state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads),
                   "param_norm": optax.tree.norm(params), **aux}
        new_state = state.replace(step=state.step + 1, params=params, rest=new_rest,
                                  opt_state=opt_state)
        return new_state, metrics

    return jax.jit(train_step, donate_argnums=(0,) if donate else ())


def freeze_mask(params: Any, frozen_prefixes: tuple[str, ...]) -> Any:
    """Labels 'frozen' / 'train' for ``optax.multi_transform``: a parameter is frozen when
    its attribute path starts with one of the dotted ``frozen_prefixes`` ("encoder",
    "encoder.conv1")."""
    prefixes = [tuple(p.split(".")) for p in frozen_prefixes]

    def label(path, _):
        names = tuple(str(getattr(k, "key", getattr(k, "name", k))) for k in path)
        return "frozen" if any(names[:len(p)] == p for p in prefixes) else "train"

    return jax.tree_util.tree_map_with_path(label, params)


def with_frozen(tx: optax.GradientTransformation, params: Any,
                frozen_prefixes: tuple[str, ...]) -> optax.GradientTransformation:
    """``tx`` on all params except those under ``frozen_prefixes``, which never change."""
    if not frozen_prefixes:
        return tx
    return optax.multi_transform({"train": tx, "frozen": optax.set_to_zero()},
                                 freeze_mask(params, frozen_prefixes))
