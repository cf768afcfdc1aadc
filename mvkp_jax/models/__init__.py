"""Flax NNX networks: the descriptor encoder and the pose network."""

import jax
from flax import nnx


def parameter_count(module: nnx.Module) -> int:
    """Number of trainable parameters (``nnx.Param`` entries) of ``module``; works on an
    ``nnx.eval_shape`` abstract module too."""
    return sum(int(x.size) for x in jax.tree.leaves(nnx.state(module, nnx.Param)))
