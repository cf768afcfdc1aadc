"""map_batches equals one call on the whole array, with every chunk the same shape."""

import numpy as np
import pytest

from mvkp_jax.batching import map_batches


def test_chunks_are_padded_to_one_shape_and_trimmed():
    shapes = []

    def fn(x):
        shapes.append(x.shape)
        return x * 2, x.sum(-1)

    x = np.arange(7 * 3, dtype=np.float32).reshape(7, 3)
    doubled, sums = map_batches(fn, x, 3)
    np.testing.assert_array_equal(doubled, x * 2)
    np.testing.assert_array_equal(sums, x.sum(-1))
    assert shapes == [(3, 3)] * 3
    np.testing.assert_array_equal(map_batches(lambda a: a + 1, x, 10), x + 1)
    with pytest.raises(ValueError, match="positive"):
        map_batches(fn, x, 0)
