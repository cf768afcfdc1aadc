"""Random per-part translations of the correspondence maps: a stage-2 training augmentation.

A correspondence map says where in the query each template keypoint matched. On a chair of a
style never trained on (an office chair's 5-star base, a stool's short legs) the matches can
be as good as in-family and still sit in a layout unlike any training chair's. Translating
each part's maps by its own random offset (and each keypoint's by a smaller one) shows the
pose network layouts beyond the training shapes'. A keypoint's offset is the same in all m
views: the views share one query, so its layout moves, not the templates'. Not in the
authors' recipe (``model.pose.part_shift``, ``model.pose.keypoint_shift`` in the configs).

Offsets are fractions of the map side; a map moves by bilinear resampling with zero fill (an
empty cell is what no match gives).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy import ndimage

from mvkp_jax.correspondence import group_membership, keypoints_per_view


def check_layout_jitter(part_shift: float, keypoint_shift: float) -> None:
    """Raise ``ValueError`` naming the field when a shift is out of [0, 0.5]."""
    for name, value in (("part_shift", part_shift), ("keypoint_shift", keypoint_shift)):
        if not (np.isfinite(value) and 0.0 <= value <= 0.5):
            raise ValueError(f"{name} must be in [0, 0.5] (a fraction of the map side); "
                             f"got {value}")


def draw_offsets(key: jax.Array, batch: int, groups: tuple[tuple[int, ...], ...],
                 num_keypoints: int, *, part_shift: float, keypoint_shift: float) -> jax.Array:
    """(B, N, 2) offsets (x, y) as fractions of the map side: each group's uniform draw in
    [-part_shift, part_shift] plus each keypoint's in [-keypoint_shift, keypoint_shift]
    (keypoints in no group get only their own)."""
    member = group_membership(groups, num_keypoints)                          # (G, N)
    k_part, k_point = jax.random.split(key)
    part = jax.random.uniform(k_part, (batch, len(groups), 2), minval=-part_shift,
                              maxval=part_shift)
    point = jax.random.uniform(k_point, (batch, num_keypoints, 2), minval=-keypoint_shift,
                               maxval=keypoint_shift)
    return jnp.einsum("gn,bgc->bnc", member, part) + point


def translate_maps(maps: jax.Array, offsets: jax.Array, *, num_views: int) -> jax.Array:
    """maps (B, h, w, m*N) with keypoint k's channels (``view * N + k``) moved by
    ``offsets[b, k]`` (B, N, 2) (x, y) in units of the side: out(y, x) = in(y - oy h, x - ox w)."""
    n = keypoints_per_view(maps, num_views)
    b, h, w, _ = maps.shape
    if offsets.shape != (b, n, 2):
        raise ValueError(f"offsets must be (B, N, 2) = {(b, n, 2)}; got {offsets.shape}")
    rows, cols = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32),
                              jnp.arange(w, dtype=jnp.float32), indexing="ij")
    per_channel = jnp.tile(offsets, (1, num_views, 1))                       # (B, m*N, 2)

    def one(image, offset):  # (h, w), (2,)
        coords = [rows - offset[1] * h, cols - offset[0] * w]
        return ndimage.map_coordinates(image, coords, order=1, mode="constant", cval=0.0)

    moved = jax.vmap(jax.vmap(one, in_axes=(-1, 0), out_axes=-1))(maps.astype(jnp.float32),
                                                                   per_channel)
    return moved.astype(maps.dtype)


def jitter_layout(key: jax.Array, maps: jax.Array, groups: tuple[tuple[int, ...], ...], *,
                  num_views: int, part_shift: float, keypoint_shift: float) -> jax.Array:
    """mvK (B, h, w, m*N) with each part group and each keypoint moved at random
    (``draw_offsets``, ``translate_maps``); both shifts 0 returns ``maps`` unchanged."""
    check_layout_jitter(part_shift, keypoint_shift)
    n = keypoints_per_view(maps, num_views)
    group_membership(groups, n)  # refuse bad groups even when the shifts are 0
    if part_shift == 0 and keypoint_shift == 0:
        return maps
    offsets = draw_offsets(key, maps.shape[0], groups, n, part_shift=part_shift,
                           keypoint_shift=keypoint_shift)
    return translate_maps(maps, offsets, num_views=num_views)
