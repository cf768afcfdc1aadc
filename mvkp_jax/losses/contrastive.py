"""Correspondence losses for the descriptor network (docs/method.md section 2).

Every loss here has the signature the descriptor train step expects (an unregistered research
loss with the same signature works too)::

    loss_fn(desc1, desc2, points1, points2, valid, key, *, stride, **hyper) -> (loss, aux)

    desc1, desc2: (B, h, w, d) descriptor maps of image 1 and image 2.
    points1, points2: (B, P, 2) corresponding points (x, y) in input-image pixels (pixel
      centres at +0.5); feature-map coordinates are
      ``correspondence.keypoints_to_grid(xy, stride)``. Descriptors are
      sampled bilinearly and re-normalised (``correspondence.sample_descriptors``).
    valid: (B, P) bool, the pair is visible in both images (padding rows are False).
    key: PRNG key for the random negatives (ignored by deterministic losses).
    stride: input pixels per feature cell.
    loss: scalar; aux: dict of scalar diagnostics.

All shapes are fixed: selections are masks, never data-dependent lists, so the losses jit once.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp

from mvkp_jax.correspondence import keypoints_to_grid, sample_descriptors

Aux = dict[str, jax.Array]


def check_inputs(desc1, desc2, points1, points2, valid) -> None:
    """Raise ValueError (at trace time) naming the argument whose shape is wrong."""
    if desc1.ndim != 4:
        raise ValueError(f"desc1 must be (B, h, w, d); got {desc1.shape}")
    b, d = desc1.shape[0], desc1.shape[-1]
    if desc2.ndim != 4 or desc2.shape[0] != b or desc2.shape[-1] != d:
        raise ValueError(f"desc2 must be ({b}, h, w, {d}) like desc1; got {desc2.shape}")
    if points1.ndim != 3 or points1.shape[0] != b or points1.shape[-1] != 2:
        raise ValueError(f"points1 must be ({b}, P, 2) (x, y) pixels; got {points1.shape}")
    if points2.shape != points1.shape:
        raise ValueError(f"points2 must have points1's shape {points1.shape}; got {points2.shape}")
    if valid.shape != points1.shape[:2]:
        raise ValueError(f"valid must be {points1.shape[:2]} bool; got {valid.shape}")


def sample_points(desc: jax.Array, xy: jax.Array, stride: float) -> jax.Array:
    """Unit-norm bilinear descriptors at pixel points: desc (B, h, w, d), xy (B, P, 2) -> (B, P, d).

    ``correspondence.sample_descriptors`` per image (border clamped, re-normalised), so the
    loss sees the same keypoint descriptors as the correspondence maps.
    """
    return jax.vmap(lambda m, p: sample_descriptors(m, p, stride))(desc, xy)


def cell_centres(h: int, w: int) -> jax.Array:
    """Feature coordinates (x, y) of every cell in row-major order: (h * w, 2)."""
    ys, xs = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32),
                          indexing="ij")
    return jnp.stack([xs.ravel(), ys.ravel()], axis=-1)


def squared_distances(f: jax.Array, g: jax.Array) -> jax.Array:
    """Pairwise squared Euclidean distances: f (B, P, d), g (B, C, d) -> (B, P, C)."""
    sq = (f * f).sum(-1)[..., :, None] + (g * g).sum(-1)[..., None, :]
    return jnp.maximum(sq - 2.0 * jnp.einsum("bpd,bcd->bpc", f, g), 0.0)


def safe_norm(x: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis with a finite gradient at 0: (...)."""
    sq = (x * x).sum(-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def random_order(key: jax.Array, valid: jax.Array) -> jax.Array:
    """Per row, a random permutation of the indices with the valid ones first: (B, P) int32."""
    u = jax.random.uniform(key, valid.shape)
    return jnp.argsort(jnp.where(valid, u, 2.0), axis=-1).astype(jnp.int32)


def derangement(order: jax.Array, valid: jax.Array, shift: int = 1) -> tuple[jax.Array, jax.Array]:
    """A random derangement of the valid points of each row.

    Point ``order[r]`` (rank r among the n valid points) is sent to ``order[(r + shift) % n]``:
    a cyclic shift of a random order, so it never maps a valid point to itself (unless
    ``shift % n == 0``, which is masked) and only ever targets valid points.

    Args:
      order: (B, P) from ``random_order``; valid: (B, P) bool; shift: >= 1.
    Returns:
      target (B, P) int32 and usable (B, P) bool (valid and not mapped to itself).
    """
    n = valid.sum(-1, keepdims=True)
    ranks = jnp.arange(order.shape[-1])[None, :]
    partner = jnp.take_along_axis(order, jnp.mod(ranks + shift, jnp.maximum(n, 1)), axis=-1)
    target = jax.vmap(lambda o, p: jnp.zeros_like(o).at[o].set(p))(order, partner)
    usable = valid & (jnp.mod(shift, jnp.maximum(n, 1)) != 0)
    return target, usable


def _rank_of(order: jax.Array) -> jax.Array:
    """Inverse permutation: rank[i] = position of point i in ``order``: (B, P)."""
    ranks = jnp.broadcast_to(jnp.arange(order.shape[-1], dtype=jnp.int32), order.shape)
    return jax.vmap(lambda o, r: jnp.zeros_like(o).at[o].set(r))(order, ranks)


def nearest_cells(f1: jax.Array, desc2: jax.Array) -> jax.Array:
    """Index of the nearest descriptor in the whole map: f1 (B, P, d), desc2 (B, h, w, d).

    Returns (B, P) int32 row-major cell indices. No gradient flows through the selection.
    """
    b, h, w, d = desc2.shape
    dist = squared_distances(jax.lax.stop_gradient(f1),
                             jax.lax.stop_gradient(desc2.reshape(b, h * w, d)))
    return jnp.argmin(dist, axis=-1).astype(jnp.int32)


# The authors mine hard negatives at least 4 cells from the true match on a 56-cell map
# (224 px at stride 4): the radius is that fraction of the map, whatever its size.
AUTHORS_HARD_MIN_FRACTION = 4.0 / 56.0


def exclusion_radius(h: int, w: int, *, cells: float | None = None,
                     fraction: float = AUTHORS_HARD_MIN_FRACTION) -> float:
    """Radius in feature cells around a true match inside which no negative is taken.

    ``cells`` fixes it; otherwise it is ``fraction`` of the map's longer side (the authors'
    4 cells on 56 by default: 1.7 cells on a 24-cell map, 2 on a 28-cell map).
    """
    if cells is not None:
        return float(cells)
    return float(fraction) * max(h, w)


def far_cells(points2: jax.Array, stride: float, h: int, w: int, radius: float) -> jax.Array:
    """(B, P, h * w) bool: cell c lies more than ``radius`` cells from the match ``points2``.

    The candidate set of every whole-map negative (hard negatives, InfoNCE's denominator).
    ``points2`` (B, P, 2) are input pixels; cells are in ``cell_centres`` order.
    """
    offset = cell_centres(h, w)[None, None] - keypoints_to_grid(points2, stride)[..., None, :]
    return (offset ** 2).sum(-1) > radius ** 2


def _contrastive(desc1, desc2, points1, points2, valid, key, *, stride, margin,
                 num_negatives, hard_fraction, hard_min_cells, hard_min_fraction,
                 random_min_cells, form: Literal["code", "paper"]) -> tuple[jax.Array, Aux]:
    check_inputs(desc1, desc2, points1, points2, valid)
    if num_negatives < 1:
        raise ValueError(f"num_negatives must be >= 1; got {num_negatives}")
    if not 0.0 <= hard_fraction <= 1.0:
        raise ValueError(f"hard_fraction must lie in [0, 1]; got {hard_fraction}")
    b, h, w, d = desc2.shape
    radius = exclusion_radius(h, w, cells=hard_min_cells, fraction=hard_min_fraction)
    f1 = sample_points(desc1, points1, stride)
    f2 = sample_points(desc2, points2, stride)
    pos_sq = ((f1 - f2) ** 2).sum(-1)
    grid2 = keypoints_to_grid(points2, stride)

    order = random_order(key, valid)
    # The first hard_fraction of the random order get a hard first negative if one exists
    # (1.0, the authors' rule: every hard negative found replaces the random one).
    n_hard_max = jnp.floor(hard_fraction * valid.sum(-1, keepdims=True))
    nearest = nearest_cells(f1, desc2)
    offset = cell_centres(h, w)[nearest] - grid2
    far_enough = (offset ** 2).sum(-1) > radius ** 2
    use_hard = valid & (_rank_of(order) < n_hard_max) & far_enough
    hard_desc = jnp.take_along_axis(desc2.reshape(b, h * w, d), nearest[..., None], axis=1)

    neg_sum, n_neg, neg_dist_sum = 0.0, 0.0, 0.0
    for shift in range(1, num_negatives + 1):
        target, usable = derangement(order, valid, shift)
        # A random mismatch whose location coincides with the true match (shared skeleton
        # endpoints, crossing edges) is a positive in disguise: never use it.
        if random_min_cells > 0:
            gap = jnp.take_along_axis(grid2, target[..., None], axis=1) - grid2
            usable = usable & ((gap ** 2).sum(-1) > random_min_cells ** 2)
        neg = jnp.take_along_axis(f2, target[..., None], axis=1)
        if shift == 1:
            neg = jnp.where(use_hard[..., None], hard_desc, neg)
            usable = usable | use_hard
        dist = safe_norm(f1 - neg)
        hinge = (jax.nn.relu(margin - dist) ** 2 if form == "code"
                 else jax.nn.relu(margin - dist ** 2))
        neg_sum = neg_sum + jnp.where(usable, hinge, 0.0).sum()
        neg_dist_sum = neg_dist_sum + jnp.where(usable, dist, 0.0).sum()
        n_neg = n_neg + usable.sum()

    n_pos = valid.sum()
    pos_sum = jnp.where(valid, pos_sq, 0.0).sum()
    loss = (pos_sum + neg_sum) / (2.0 * jnp.maximum(n_pos + n_neg, 1))
    aux = {
        "pos_loss": pos_sum / jnp.maximum(n_pos, 1),
        "neg_loss": neg_sum / jnp.maximum(n_neg, 1),
        "neg_dist": neg_dist_sum / jnp.maximum(n_neg, 1),
        "num_pos": n_pos.astype(jnp.float32),
        "num_neg": jnp.asarray(n_neg, jnp.float32),
        "hard_fraction": use_hard.sum() / jnp.maximum(n_pos, 1),
    }
    return loss, aux


def contrastive_loss(desc1: jax.Array, desc2: jax.Array, points1: jax.Array,
                     points2: jax.Array, valid: jax.Array, key: jax.Array, *, stride: float,
                     margin: float = 1.0, num_negatives: int = 1, hard_fraction: float = 1.0,
                     hard_min_cells: float | None = None,
                     hard_min_fraction: float = AUTHORS_HARD_MIN_FRACTION,
                     random_min_cells: float = 1.0) -> tuple[jax.Array, Aux]:
    """UCN correspondence contrastive loss, the authors' code form (module docstring: I/O).

    L = 1 / (2 N) * [sum_pos ||f - f'||^2 + sum_neg max(0, margin - ||f - f'||)^2], with N the
    number of positive plus negative pairs in the batch. Positives: every valid pair.
    Negatives: ``num_negatives`` per positive from random derangements of the valid points
    (point i of image 1 against the match of point pi(i) in image 2), never one whose location
    lies within ``random_min_cells`` of the true match (1 cell: the bilinear support, where
    the "negative" shares its cells with the match; 0 disables the rule). In the first
    set, a ``hard_fraction`` of the points (chosen at random; 1.0 = all, the authors' rule)
    instead use the nearest descriptor in the whole of ``desc2`` when that cell lies outside
    the exclusion radius around the true match (otherwise the random negative stays). The
    radius is ``hard_min_cells`` cells if given, else ``hard_min_fraction`` of the map's
    longer side (``exclusion_radius``: the authors' 4 cells on a 56-cell map).

    The project's first mining rule (before the authors' rules were matched) is
    ``hard_fraction=0.5, hard_min_cells=4.0, random_min_cells=0.0``.

    Example:
      >>> loss, aux = contrastive_loss(d1, d2, p1, p2, valid, jax.random.key(0), stride=4)
    """
    return _contrastive(desc1, desc2, points1, points2, valid, key, stride=stride,
                        margin=margin, num_negatives=num_negatives, hard_fraction=hard_fraction,
                        hard_min_cells=hard_min_cells, hard_min_fraction=hard_min_fraction,
                        random_min_cells=random_min_cells, form="code")


def contrastive_paper_loss(desc1: jax.Array, desc2: jax.Array, points1: jax.Array,
                           points2: jax.Array, valid: jax.Array, key: jax.Array, *,
                           stride: float, margin: float = 1.0, num_negatives: int = 1,
                           hard_fraction: float = 1.0, hard_min_cells: float | None = None,
                           hard_min_fraction: float = AUTHORS_HARD_MIN_FRACTION,
                           random_min_cells: float = 1.0) -> tuple[jax.Array, Aux]:
    """``contrastive_loss`` with the paper's negative term max(0, margin - ||f - f'||^2)."""
    return _contrastive(desc1, desc2, points1, points2, valid, key, stride=stride,
                        margin=margin, num_negatives=num_negatives, hard_fraction=hard_fraction,
                        hard_min_cells=hard_min_cells, hard_min_fraction=hard_min_fraction,
                        random_min_cells=random_min_cells, form="paper")


def triplet_hardest_loss(desc1: jax.Array, desc2: jax.Array, points1: jax.Array,
                         points2: jax.Array, valid: jax.Array, key: jax.Array | None = None, *,
                         stride: float, margin: float = 0.5,
                         hard_min_cells: float | None = None,
                         hard_min_fraction: float = AUTHORS_HARD_MIN_FRACTION
                         ) -> tuple[jax.Array, Aux]:
    """Triplet loss with the hardest negative in the whole other map (research variant).

    Per valid point: max(0, margin + ||f - f'|| - ||f - g*||), g* the descriptor of ``desc2``
    nearest to f among the cells outside ``exclusion_radius`` (``hard_min_cells``, else
    ``hard_min_fraction`` of the map) of the true match; mean over the valid points that have
    such a cell. ``key`` is unused (deterministic).
    """
    del key
    check_inputs(desc1, desc2, points1, points2, valid)
    b, h, w, d = desc2.shape
    f1 = sample_points(desc1, points1, stride)
    f2 = sample_points(desc2, points2, stride)
    flat2 = desc2.reshape(b, h * w, d)
    radius = exclusion_radius(h, w, cells=hard_min_cells, fraction=hard_min_fraction)
    far = far_cells(points2, stride, h, w, radius)
    dist = squared_distances(jax.lax.stop_gradient(f1), jax.lax.stop_gradient(flat2))
    hardest = jnp.argmin(jnp.where(far, dist, jnp.inf), axis=-1)
    neg = jnp.take_along_axis(flat2, hardest[..., None], axis=1)
    counted = valid & far.any(-1)
    d_pos, d_neg = safe_norm(f1 - f2), safe_norm(f1 - neg)
    per_point = jax.nn.relu(margin + d_pos - d_neg)
    n = jnp.maximum(counted.sum(), 1)
    loss = jnp.where(counted, per_point, 0.0).sum() / n
    aux = {
        "pos_dist": jnp.where(counted, d_pos, 0.0).sum() / n,
        "neg_dist": jnp.where(counted, d_neg, 0.0).sum() / n,
        "active_fraction": (counted & (per_point > 0)).sum() / n,
    }
    return loss, aux


def infonce_loss(desc1: jax.Array, desc2: jax.Array, points1: jax.Array, points2: jax.Array,
                 valid: jax.Array, key: jax.Array | None = None, *, stride: float,
                 temperature: float = 0.1,
                 exclude_cells: float = 1.5) -> tuple[jax.Array, Aux]:
    """InfoNCE of each point against the whole other map (research variant).

    Per valid point: -log softmax over [<f, f'>, <f, g_c> for cells c further than
    ``exclude_cells`` from the true match] / temperature, taken at the positive. The cells
    next to the match are left out because bilinear sampling makes them near-positives.
    ``key`` is unused (deterministic). aux["top1"]: the positive beats every counted cell.
    """
    del key
    check_inputs(desc1, desc2, points1, points2, valid)
    b, h, w, d = desc2.shape
    f1 = sample_points(desc1, points1, stride)
    f2 = sample_points(desc2, points2, stride)
    pos = (f1 * f2).sum(-1) / temperature
    cells = jnp.einsum("bpd,bcd->bpc", f1, desc2.reshape(b, h * w, d)) / temperature
    cells = jnp.where(far_cells(points2, stride, h, w, exclude_cells), cells, -jnp.inf)
    per_point = jax.nn.logsumexp(jnp.concatenate([pos[..., None], cells], -1), -1) - pos
    n = jnp.maximum(valid.sum(), 1)
    loss = jnp.where(valid, per_point, 0.0).sum() / n
    top1 = valid & (pos > cells.max(-1))
    return loss, {"top1": top1.sum() / n}
