"""Keypoint descriptors and multi-view keypoint correspondence maps (mvK), docs/method.md section 2.

Coordinates. Keypoints are (x, y) in input-image pixels with pixel centres at +0.5
(``mvkp_jax.data.batch``). In the stride-4 encoder (conv1 7x7/2 padding 3, pool1 3x3/2
padding 1, then stride-1 'same' layers) the receptive field of feature cell (i, j) is centred
on input pixel (s*i, s*j), i.e. at pixel coordinates (s*j + 0.5, s*i + 0.5)
(``CELL_CENTRE_OFFSET``; the encoder's tests measure it). A keypoint therefore sits at
feature-grid coordinates ``(u, v) = ((x - 0.5) / s, (y - 0.5) / s)``, where integer (u, v) is
a cell centre, and ``grid_to_keypoints`` inverts that. Bilinear sampling clamps (u, v) to the
grid (border clamp); ``mode="nearest"`` takes the authors' cell ``floor(x / s)`` (clamped),
which lies up to half a cell off the receptive-field centre.

Layout of mvK. ``correspondence_maps`` returns (B, h, w, m*N) NHWC with channel
``view * N + k`` (keypoint k of template view ``view``): the pose network's correlation branch
consumes exactly this layout. Each channel is one map over the query's h*w cells.

Variants of one map (descriptors unit norm, so s = <L1(x_k), L2(i, j)> lies in [-1, 1]):

* ``"softmax"`` (paper, default): C = softmax over all (i, j) of relu(s) / temperature.
  With temperature 1 the logits span at most [0, 1] and the map over 56*56 cells is nearly
  flat (peak ~1e-3); ``DEFAULT_TEMPERATURE`` was chosen by measuring peak value and effective
  support (exp(entropy)) on a spatially smooth descriptor field (the ``temperature_sweep``
  of ``benchmarks/correspondence.py``; figures at ``DEFAULT_TEMPERATURE``).
* ``"authors"``: the authors' code, 10 * relu(s) / sum_(i,j) exp(relu(s)), optionally after a
  bilinear resize of the query map (``resize_to=28`` as in their code; no re-normalisation,
  no antialiasing, which is what ``F.interpolate(mode="bilinear")`` did). No temperature.

Invisible template keypoints (``keypoint_mask`` False) give all-zero maps.

Performance: the fast path (``correspondence_maps``) is one GEMM plus a fused relu / softmax;
its measured figures (against PyTorch, NumPy and the GEMM floor, the XLA options and the
bfloat16-input precision that were tried) live in RESULTS.md (benchmarks table), and come from
``python -m benchmarks.correspondence``. For latency-bound calls on CPU, synchronous dispatch
(``jax.config.update("jax_cpu_enable_async_dispatch", False)``, set by the application before
its first computation) removed the ~70 us hand-off of each call to the CPU client's worker
thread on a loaded 2-core machine; the library does not set it: it is process-wide, and it
takes away the overlap of host work with computation that training loops rely on.

NaN policy. Shapes are checked at trace time (``ValueError`` naming the argument). Values are not
checked inside the compiled functions, which would add a host callback (``jax.debug``) or a
``checkify`` error state to every call; instead ``check_finite`` is a host-side check the
inference path runs once on its inputs (cached template descriptors, query images).
"""

from __future__ import annotations

import functools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

Variant = Literal["softmax", "authors"]
VARIANTS: tuple[str, ...] = ("softmax", "authors")

DEFAULT_STRIDE = 4
# Pixel coordinate of the centre of feature cell 0 (see the module docstring).
CELL_CENTRE_OFFSET = 0.5
# Measured (benchmarks/correspondence.py, temperature_sweep: 56x56 Gaussian-smoothed random
# unit-descriptor field, smoothing 1-2 cells, keypoint descriptor = the field at one cell plus
# noise, cos 0.95): T = 1 spreads the map over ~3120 of 3136 cells (peak 8e-4); T = 0.1 over
# 23-33 effective cells (exp entropy) with 77-81% of the mass within 2 cells of the match;
# T = 0.05 over 1.5-9 cells with 97-100% there; T = 0.01 is one-hot. Trained descriptors have a
# higher background similarity than this field, which flattens maps, hence the lower end.
DEFAULT_TEMPERATURE = 0.05
NORM_EPS = 1e-12  # lower bound of a norm in ``l2_normalize``
_LANES = 16                  # float32 lanes of an AVX-512 vector
_CONSTANT_SHIFT_MIN_T = 1.0 / 64


# --------------------------------------------------------------------------- input checks


def _check_rank(name: str, x: jax.Array, rank: int, expected: str) -> None:
    if x.ndim != rank:
        raise ValueError(f"{name} must have shape {expected}; got {tuple(x.shape)}")


def _check_descriptor_map(name: str, x: jax.Array, rank: int, expected: str) -> None:
    """Rank check plus a refusal of what is almost surely an RGB image (d == 3)."""
    _check_rank(name, x, rank, expected)
    if x.shape[-1] == 3:
        raise ValueError(
            f"{name} must be an NHWC descriptor map {expected}; got {tuple(x.shape)}, whose "
            "last axis of 3 looks like an RGB image (run the encoder first)")


def _check_same_d(map_name: str, map_shape: tuple[int, ...], desc_name: str,
                  d: int, expected: str) -> None:
    if map_shape[-1] == d:
        return
    hint = ""
    if len(map_shape) >= 3 and map_shape[-3] == d:
        hint = f" ({map_name} looks like NCHW: descriptors must be on the LAST axis, NHWC)"
    raise ValueError(f"{map_name} {expected} has d={map_shape[-1]} but {desc_name} has d={d}; "
                     f"got {map_name} {tuple(map_shape)}{hint}")


def check_finite(name: str, x: ArrayLike) -> None:
    """Host-side NaN / inf check for inputs of the compiled functions.

    Args:
      name: argument name used in the error.
      x: any array (brought to the host).

    Raises:
      ValueError: naming ``name`` and how many entries are not finite.
    """
    arr = np.asarray(x)
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(f"{name} contains {int(bad.sum())} NaN or infinite values "
                         f"(of {arr.size}, shape {arr.shape})")


# --------------------------------------------------------------------------- descriptors


def keypoints_to_grid(keypoints_xy: ArrayLike, stride: int = DEFAULT_STRIDE) -> jax.Array:
    """Input-image pixel coordinates -> feature-grid coordinates (cell centres are integers).

    Args:
      keypoints_xy: (..., 2) pixel (x, y), pixel centres at +0.5.
      stride: encoder stride s.

    Returns:
      (..., 2) grid (u, v) = ((x - CELL_CENTRE_OFFSET) / s, (y - CELL_CENTRE_OFFSET) / s).
    """
    return (jnp.asarray(keypoints_xy, jnp.float32) - CELL_CENTRE_OFFSET) / stride


def grid_to_keypoints(grid_uv: ArrayLike, stride: int = DEFAULT_STRIDE) -> jax.Array:
    """Inverse of ``keypoints_to_grid``: (..., 2) grid (u, v) -> (..., 2) pixel (x, y)."""
    return jnp.asarray(grid_uv, jnp.float32) * stride + CELL_CENTRE_OFFSET


def l2_normalize(x: jax.Array, eps: float = NORM_EPS) -> jax.Array:
    """(..., d) -> (..., d): x / max(||x||, eps) over the last axis.

    The rsqrt of the squared norm clamped at eps**2: unit norm, zero at x = 0, and a finite
    gradient there. The one L2 normaliser of the package (encoder head and sampling).
    """
    # jnp.square, not x * x: the encoder head's gradients stay bit-identical to its former
    # normaliser (XLA contracts the backward of x * x differently).
    return x * jax.lax.rsqrt(jnp.maximum(jnp.sum(jnp.square(x), axis=-1, keepdims=True),
                                         eps ** 2))


def sample_descriptors(desc_map: ArrayLike, keypoints_xy: ArrayLike,
                       stride: int = DEFAULT_STRIDE, *,
                       mode: Literal["bilinear", "nearest"] = "bilinear") -> jax.Array:
    """Descriptors of one map at keypoint locations.

    Bilinear interpolation of unit vectors shortens them, so the result is re-normalised to
    unit norm (the correspondence logits then stay cosine similarities in [-1, 1]).

    Args:
      desc_map: (h, w, d) descriptor map, NHWC without batch.
      keypoints_xy: (N, 2) keypoints (x, y) in input pixels.
      stride: encoder stride.
      mode: ``"bilinear"`` (border clamp) or ``"nearest"`` (cell floor(x / stride), clamped).

    Returns:
      (N, d) unit-norm descriptors.
    """
    desc_map = jnp.asarray(desc_map)
    keypoints_xy = jnp.asarray(keypoints_xy, jnp.float32)
    _check_descriptor_map("desc_map", desc_map, 3, "(h, w, d)")
    _check_rank("keypoints_xy", keypoints_xy, 2, "(N, 2)")
    if keypoints_xy.shape[-1] != 2:
        raise ValueError(f"keypoints_xy must have shape (N, 2) (x, y); got {keypoints_xy.shape}")
    h, w, _ = desc_map.shape
    if mode == "nearest":
        j = jnp.clip(jnp.floor(keypoints_xy[:, 0] / stride), 0, w - 1).astype(jnp.int32)
        i = jnp.clip(jnp.floor(keypoints_xy[:, 1] / stride), 0, h - 1).astype(jnp.int32)
        return l2_normalize(desc_map[i, j])
    if mode != "bilinear":
        raise ValueError(f"mode must be 'bilinear' or 'nearest'; got {mode!r}")
    uv = keypoints_to_grid(keypoints_xy, stride)
    u = jnp.clip(uv[:, 0], 0.0, w - 1.0)
    v = jnp.clip(uv[:, 1], 0.0, h - 1.0)
    j0 = jnp.floor(u).astype(jnp.int32)
    i0 = jnp.floor(v).astype(jnp.int32)
    j1 = jnp.minimum(j0 + 1, w - 1)
    i1 = jnp.minimum(i0 + 1, h - 1)
    fu = (u - j0)[:, None]
    fv = (v - i0)[:, None]
    top = desc_map[i0, j0] * (1 - fu) + desc_map[i0, j1] * fu
    bottom = desc_map[i1, j0] * (1 - fu) + desc_map[i1, j1] * fu
    return l2_normalize(top * (1 - fv) + bottom * fv)


def template_keypoint_descriptors(template_maps: ArrayLike, template_keypoints: ArrayLike,
                                  stride: int = DEFAULT_STRIDE, *,
                                  mode: Literal["bilinear", "nearest"] = "bilinear"
                                  ) -> jax.Array:
    """Keypoint descriptors of the m template views (cache these at inference).

    Args:
      template_maps: (m, h, w, d) descriptor maps of the template renders.
      template_keypoints: (m, N, 2) projected template keypoints (x, y) in input pixels.
      stride: encoder stride.
      mode: see ``sample_descriptors``.

    Returns:
      (m, N, d) unit-norm keypoint descriptors.
    """
    template_maps = jnp.asarray(template_maps)
    template_keypoints = jnp.asarray(template_keypoints, jnp.float32)
    _check_descriptor_map("template_maps", template_maps, 4, "(m, h, w, d)")
    _check_rank("template_keypoints", template_keypoints, 3, "(m, N, 2)")
    if (template_keypoints.shape[0] != template_maps.shape[0]
            or template_keypoints.shape[-1] != 2):
        raise ValueError(f"template_keypoints must have shape (m={template_maps.shape[0]}, N, 2);"
                         f" got {template_keypoints.shape}")
    sample = functools.partial(sample_descriptors, stride=stride, mode=mode)
    return jax.vmap(sample)(template_maps, template_keypoints)


# --------------------------------------------------------------------------- reference path


def _resize(query_map: jax.Array, resize_to: int | None) -> jax.Array:
    """Bilinear, half-pixel, no antialiasing: (..., h, w, d) -> (..., r, r, d)."""
    if resize_to is None or query_map.shape[-3:-1] == (resize_to, resize_to):
        return query_map
    shape = (*query_map.shape[:-3], resize_to, resize_to, query_map.shape[-1])
    return jax.image.resize(query_map, shape, "bilinear", antialias=False)


def pair_correspondence(query_map: ArrayLike, keypoint_desc: ArrayLike, *,
                        variant: Variant = "softmax",
                        temperature: float = DEFAULT_TEMPERATURE,
                        resize_to: int | None = None) -> jax.Array:
    """Correspondence maps of N template keypoints over one query map (reference form).

    Args:
      query_map: (h, w, d) unit-norm query descriptors.
      keypoint_desc: (N, d) unit-norm template keypoint descriptors.
      variant: ``"softmax"`` (paper) or ``"authors"`` (code), see the module docstring.
      temperature: softmax temperature (``"softmax"`` only).
      resize_to: ``"authors"`` only: bilinear resize of the query map to this square size.

    Returns:
      (h, w, N) maps (h = w = resize_to when resizing); softmax maps sum to 1 over (h, w).
    """
    query_map = jnp.asarray(query_map)
    keypoint_desc = jnp.asarray(keypoint_desc)
    _check_descriptor_map("query_map", query_map, 3, "(h, w, d)")
    _check_rank("keypoint_desc", keypoint_desc, 2, "(N, d)")
    _check_same_d("query_map", query_map.shape, "keypoint_desc", keypoint_desc.shape[-1],
                  "(h, w, d)")
    _check_variant(variant, resize_to, temperature)
    if variant == "authors":
        query_map = _resize(query_map, resize_to)
    h, w, _ = query_map.shape
    scores = jax.nn.relu(jnp.einsum("hwd,nd->hwn", query_map, keypoint_desc))
    flat = scores.reshape(h * w, -1)
    if variant == "softmax":
        out = jax.nn.softmax(flat / temperature, axis=0)
    else:
        out = 10.0 * flat / jnp.sum(jnp.exp(flat), axis=0, keepdims=True)
    return out.reshape(h, w, -1)


def _check_variant(variant: str, resize_to: int | None, temperature: float) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}; got {variant!r}")
    if isinstance(temperature, (int, float)) and not temperature > 0:
        raise ValueError(f"temperature must be > 0; got {temperature}")
    if resize_to is not None and variant != "authors":
        raise ValueError("resize_to is part of the 'authors' variant only")


def _check_maps_inputs(query_maps: jax.Array, keypoint_desc: jax.Array,
                       keypoint_mask: jax.Array | None) -> None:
    _check_descriptor_map("query_maps", query_maps, 4, "(B, h, w, d)")
    _check_rank("keypoint_desc", keypoint_desc, 3, "(m, N, d)")
    _check_same_d("query_maps", query_maps.shape, "keypoint_desc", keypoint_desc.shape[-1],
                  "(B, h, w, d)")
    if keypoint_mask is not None and keypoint_mask.shape != keypoint_desc.shape[:2]:
        raise ValueError(f"keypoint_mask must have shape (m, N) = {keypoint_desc.shape[:2]} "
                         f"like keypoint_desc; got {keypoint_mask.shape}")


def correspondence_maps_reference(query_maps: ArrayLike, keypoint_desc: ArrayLike, *,
                                  variant: Variant = "softmax",
                                  temperature: float = DEFAULT_TEMPERATURE,
                                  keypoint_mask: ArrayLike | None = None,
                                  resize_to: int | None = None) -> jax.Array:
    """mvK by ``jax.vmap`` of ``pair_correspondence`` over views, then batch.

    The readable definition that ``correspondence_maps`` is tested against; same arguments
    and result.
    """
    query_maps, keypoint_desc = jnp.asarray(query_maps), jnp.asarray(keypoint_desc)
    mask = None if keypoint_mask is None else jnp.asarray(keypoint_mask)
    _check_maps_inputs(query_maps, keypoint_desc, mask)
    pair = functools.partial(pair_correspondence, variant=variant, temperature=temperature,
                             resize_to=resize_to)
    over_views = jax.vmap(pair, in_axes=(None, 0))              # -> (m, h, w, N)
    maps = jax.vmap(over_views, in_axes=(0, None))(query_maps, keypoint_desc)
    b, m, h, w, n = maps.shape
    maps = jnp.transpose(maps, (0, 2, 3, 1, 4))                 # (B, h, w, m, N)
    if mask is not None:
        maps = jnp.where(mask, maps, 0.0)
    return maps.reshape(b, h, w, m * n)


# --------------------------------------------------------------------------- fast path


def correspondence_maps(query_maps: ArrayLike, keypoint_desc: ArrayLike, *,
                        variant: Variant = "softmax",
                        temperature: float = DEFAULT_TEMPERATURE,
                        keypoint_mask: ArrayLike | None = None,
                        resize_to: int | None = None) -> jax.Array:
    """Multi-view keypoint correspondence maps mvK (the optimised path; jit it).

    One GEMM of the (B*h*w, d) query matrix against the (d, m*N) stacked keypoint matrix
    (channels zero-padded to a multiple of 16), then relu and a softmax over the spatial axis
    in the output's NHWC layout, which XLA CPU compiles into one YNNPACK fusion. For a
    concrete temperature >= 1/64 the softmax subtracts the logit bound 1 / T instead of the
    per-map max (see ``_softmax_shift``), which assumes unit-norm descriptors (scores <=
    1 + 88 T stay finite). Equal to ``correspondence_maps_reference`` to float32 rounding.

    Args:
      query_maps: (B, h, w, d) unit-norm query descriptor maps (NHWC).
      keypoint_desc: (m, N, d) unit-norm template keypoint descriptors.
      variant: ``"softmax"`` (paper) or ``"authors"`` (code).
      temperature: softmax temperature (``"softmax"`` only).
      keypoint_mask: (m, N) bool, False for invisible template keypoints (zero maps); None =
        all visible.
      resize_to: ``"authors"`` only: bilinear resize of the query maps to this square size.

    Returns:
      (B, h, w, m*N) maps, channel ``view * N + k``.

    Example:
      >>> q = jnp.ones((2, 7, 7, 16)) / 4.0
      >>> kd = jnp.ones((3, 5, 16)) / 4.0
      >>> jax.jit(correspondence_maps)(q, kd).shape
      (2, 7, 7, 15)
    """
    query_maps, keypoint_desc = jnp.asarray(query_maps), jnp.asarray(keypoint_desc)
    mask = None if keypoint_mask is None else jnp.asarray(keypoint_mask)
    _check_maps_inputs(query_maps, keypoint_desc, mask)
    _check_variant(variant, resize_to, temperature)
    if variant == "authors":
        query_maps = _resize(query_maps, resize_to)
    b, h, w, d = query_maps.shape
    channels = keypoint_desc.shape[0] * keypoint_desc.shape[1]
    # Zero rows pad the channel axis to a whole number of 16-float vectors: the spatial
    # reductions then run on full SIMD lanes; the padded maps are dropped at the end.
    stacked = jnp.pad(keypoint_desc.reshape(channels, d), ((0, -channels % _LANES), (0, 0)))
    scores = jnp.dot(query_maps.reshape(b * h * w, d), stacked.T)   # (B*h*w, C'), row view*N+k
    scores = jax.nn.relu(scores).reshape(b, h * w, -1)
    if variant == "softmax":
        logits = scores / temperature
        e = jnp.exp(logits - _softmax_shift(logits, temperature))
        maps = e / jnp.sum(e, axis=1, keepdims=True)
    else:
        maps = 10.0 * scores / jnp.sum(jnp.exp(scores), axis=1, keepdims=True)
    maps = maps[..., :channels]
    if mask is not None:
        maps = jnp.where(mask.reshape(-1), maps, 0.0)
    return maps.reshape(b, h, w, channels)


def similarity_maps(query_maps: ArrayLike, keypoint_desc: ArrayLike,
                    keypoint_mask: ArrayLike | None = None, *,
                    resize_to: int | None = None) -> jax.Array:
    """relu(cosine) of every query cell with every template keypoint, in mvK's layout: the
    match strength that the softmax maps normalise away.

    Args:
      query_maps: (B, h, w, d) unit-norm query descriptor maps.
      keypoint_desc: (m, N, d) unit-norm template keypoint descriptors.
      keypoint_mask: (m, N) bool, False for invisible template keypoints (zero maps).
      resize_to: bilinear resize of the query maps first (as the "authors" variant does).
    Returns:
      (B, h, w, m*N) in [0, 1], channel ``view * N + k``.
    """
    query_maps, keypoint_desc = jnp.asarray(query_maps), jnp.asarray(keypoint_desc)
    mask = None if keypoint_mask is None else jnp.asarray(keypoint_mask)
    _check_maps_inputs(query_maps, keypoint_desc, mask)
    query_maps = _resize(query_maps, resize_to)
    b, h, w, _ = query_maps.shape
    m, n, d = keypoint_desc.shape
    sims = jax.nn.relu(jnp.einsum("bhwd,cd->bhwc", query_maps, keypoint_desc.reshape(m * n, d)))
    if mask is not None:
        sims = jnp.where(mask.reshape(-1), sims, 0.0)
    return sims


def keypoint_summary(maps: jax.Array, similarities: jax.Array) -> jax.Array:
    """Each map read as a located keypoint: its expected cell (soft-argmax, both axes in
    [-1, 1] from the first cell's centre to the last's) and its match strength (the peak
    similarity), the pose from a 2D keypoint layout in a form that needs no convolution.

    Args:
      maps: (B, h, w, C) correspondence maps, each summing to 1 or all zero (masked).
      similarities: (B, h, w, C) their ``similarity_maps``.
    Returns:
      (B, 3 * C): [E[x] of every map, E[y] of every map, peak of every map]; a masked map
      gives 0, 0, 0.
    """
    if maps.ndim != 4 or maps.shape != similarities.shape:
        raise ValueError(f"maps and similarities must be (B, h, w, C) alike; got {maps.shape}"
                         f", {similarities.shape}")
    _, h, w, _ = maps.shape
    ys = jnp.linspace(-1.0, 1.0, h) if h > 1 else jnp.zeros(1)
    xs = jnp.linspace(-1.0, 1.0, w) if w > 1 else jnp.zeros(1)
    ex = jnp.einsum("bhwc,w->bc", maps, xs)
    ey = jnp.einsum("bhwc,h->bc", maps, ys)
    return jnp.concatenate([ex, ey, jnp.max(similarities, axis=(1, 2))], axis=-1)


def _softmax_shift(logits: jax.Array, temperature: float) -> jax.Array | float:
    """What to subtract before exp: a constant when that is safe, else the per-map max.

    For unit-norm descriptors the logits lie in [0, 1 / T]; with a concrete T >= 1/64,
    exp(logit - 1 / T) lies in [e^-64, 1] (no overflow, no underflow), which saves a full
    max-reduction pass over the (B, h*w, C) scores. Equal to the max shift up to rounding.
    """
    if isinstance(temperature, (int, float)) and temperature >= _CONSTANT_SHIFT_MIN_T:
        return 1.0 / temperature
    return jnp.max(logits, axis=1, keepdims=True)


def keypoints_per_view(maps: jax.Array, num_views: int) -> int:
    """N of mvK maps (B, h, w, m*N); ``ValueError`` for another rank or a channel count that
    is not ``num_views`` blocks."""
    _check_rank("maps", maps, 4, "(B, h, w, m*N)")
    if num_views < 1 or maps.shape[-1] % num_views:
        raise ValueError(f"maps' {maps.shape[-1]} channels are not num_views={num_views} "
                         "blocks of N keypoints")
    return maps.shape[-1] // num_views


def group_membership(groups: tuple[tuple[int, ...], ...], num_keypoints: int) -> np.ndarray:
    """(G, N) float32, 1 where keypoint n is in group g; ``ValueError`` unless there is at
    least one group and each is a non-empty set of indices in [0, N)."""
    n = num_keypoints
    if not groups or any(not g or min(g) < 0 or max(g) >= n for g in groups):
        raise ValueError(f"groups must be non-empty groups of keypoint indices in [0, {n}); "
                         f"got {groups}")
    member = np.zeros((len(groups), n), np.float32)
    for g, keypoints in enumerate(groups):
        member[g, list(keypoints)] = 1.0
    return member


def drop_keypoint_groups(key: jax.Array, maps: jax.Array,
                         groups: tuple[tuple[int, ...], ...], *, num_views: int,
                         prob: float) -> jax.Array:
    """mvK with whole keypoint groups zeroed per example: a training augmentation.

    Each example draws, for each group independently, whether it is dropped (probability
    ``prob``); a dropped group's maps become zero in all ``num_views`` views, which is what an
    invisible template keypoint gives (``keypoint_mask``). Keypoints in no group are kept.
    Meant for the part groups of a schema (``KeypointSchema.part_groups``: legs, seat,
    back), so that the pose network cannot lean on one part whose look or place a new shape
    changes (a 5-star base for legs, no back).

    Args:
      key: PRNG key.
      maps: (B, h, w, m*N), channel ``view * N + k`` (``correspondence_maps``).
      groups: keypoint indices in [0, N), each group non-empty.
      num_views: m.
      prob: drop probability in [0, 1).
    Returns:
      maps' shape and dtype.
    """
    if not 0.0 <= prob < 1.0:
        raise ValueError(f"prob must be in [0, 1); got {prob}")
    member = group_membership(groups, keypoints_per_view(maps, num_views))   # (G, N)
    dropped = jax.random.bernoulli(key, prob, (maps.shape[0], len(groups)))   # (B, G)
    dropped_keypoints = dropped.astype(jnp.float32) @ member > 0                # (B, N)
    keep = jnp.tile(~dropped_keypoints, (1, num_views))                         # (B, m*N)
    return jnp.where(keep[:, None, None, :], maps, jnp.zeros((), maps.dtype))
