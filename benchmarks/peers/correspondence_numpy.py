"""NumPy peer of ``mvkp_jax.correspondence.correspondence_maps`` (softmax variant).

The same math written the way a careful NumPy user would: one BLAS GEMM of the (B*h*w, d)
query matrix against the stacked (d, m*N) keypoint matrix, then relu and a numerically stable
softmax over the spatial axis, in place where possible.
"""

from __future__ import annotations

import numpy as np


def correspondence_maps_numpy(query_maps: np.ndarray, keypoint_desc: np.ndarray, *,
                              temperature: float, keypoint_mask: np.ndarray | None = None
                              ) -> np.ndarray:
    """mvK in NumPy.

    Args:
      query_maps: (B, h, w, d) float32 unit-norm descriptors.
      keypoint_desc: (m, N, d) float32 unit-norm keypoint descriptors.
      temperature: softmax temperature.
      keypoint_mask: (m, N) bool or None.

    Returns:
      (B, h, w, m*N) float32 maps, channel view * N + k.
    """
    b, h, w, d = query_maps.shape
    scores = query_maps.reshape(b * h * w, d) @ keypoint_desc.reshape(-1, d).T
    np.maximum(scores, 0.0, out=scores)
    scores /= temperature
    scores = scores.reshape(b, h * w, -1)
    scores -= scores.max(axis=1, keepdims=True)
    np.exp(scores, out=scores)
    # NumPy sums a strided axis sequentially (pairwise summation is for contiguous axes only):
    # in float32 that is 4e-5 off over 3136 cells, so accumulate in float64.
    scores /= scores.sum(axis=1, keepdims=True, dtype=np.float64).astype(scores.dtype)
    if keypoint_mask is not None:
        scores *= keypoint_mask.reshape(-1)
    return scores.reshape(b, h, w, -1)
