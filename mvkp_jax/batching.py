"""Run a jitted function over a long array in fixed-size chunks (one compilation)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np


def map_batches(fn: Callable[[jax.Array], object], array: np.ndarray, batch_size: int):
    """``fn`` over ``array`` (N, ...) in chunks of ``batch_size`` rows.

    The last chunk is padded by repeating its last row, so ``fn`` always sees the same shape;
    the padded rows' outputs are dropped. ``fn`` returns an array or a tuple of arrays with a
    leading batch axis; the result has the same structure with N rows, as NumPy arrays.
    """
    if batch_size <= 0:
        raise ValueError(f"batch_size must be positive; got {batch_size}")
    outputs = []
    for start in range(0, len(array), batch_size):
        chunk = np.asarray(array[start:start + batch_size])
        n = len(chunk)
        if n < batch_size:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], batch_size - n, 0)])
        out = fn(jnp.asarray(chunk))
        outputs.append(jax.tree.map(lambda x, n=n: np.asarray(x)[:n], out))
    return jax.tree.map(lambda *parts: np.concatenate(parts), *outputs)
