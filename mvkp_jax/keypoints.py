"""Keypoint schemas per class, skeleton densification and keypoint visibility.

The schemas (names, midpoints, skeleton edges, seat quads) are docs/method.md section 4: the
Keypoint-5 / 3D-INN order, midpoints appended after the N sparse points, 10 points per
skeleton edge, dense point ``10 * edge + j`` running from the edge's first vertex (j = 0)
to its second (j = 9).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from numpy.typing import ArrayLike

CATEGORIES = ("chair", "sofa", "bed", "table")

# category -> (ShapeNetCore v1 synset, template model id)
TEMPLATE_MODELS = {
    "chair": ("03001627", "13fdf00cde077f562f6f52615fb75fca"),
    "sofa": ("04256520", "1fd45c57ab27cb6cea65c47b660136e7"),
    "bed": ("02818832", "7c8eb4ab1f2c8bfa2fb46fb8b9b1ac9f"),
    "table": ("04379243", "e41da371550711697062f2d72cde5c95"),
}
SYNSETS = {c: synset for c, (synset, _) in TEMPLATE_MODELS.items()}

Pair = tuple[int, int]


@dataclasses.dataclass(frozen=True)
class KeypointSchema:
    """One class's sparse keypoints and skeleton.

    Attributes:
      category: class name.
      names: the N sparse keypoint names, in annotation order.
      midpoints: pairs (i, j) of sparse indices; midpoint k is appended as point N + k.
      edges: skeleton edges over the extended (sparse + midpoint) index.
      seat_quad: the 4 extended indices of the seat / top face, ordered front-left,
        front-right, back-right, back-left.
      floor_edges: edges below the seat (legs, floor frame): hidden by the seat seen from above.
      back_quad: the backrest / headboard face (bottom-left, top-left, top-right,
        bottom-right seen from the front), or None.
      behind_back_edges: edges in front of the backrest: hidden by it seen from behind.
      part_groups: the sparse keypoints grouped by part kind (the four legs, the seat
        corners, ...): the points that look alike locally and differ only by where they sit
        on the object (the descriptor report's part identity).
    """

    category: str
    names: tuple[str, ...]
    midpoints: tuple[Pair, ...]
    edges: tuple[Pair, ...]
    seat_quad: tuple[int, int, int, int]
    floor_edges: tuple[Pair, ...] = ()
    back_quad: tuple[int, int, int, int] | None = None
    behind_back_edges: tuple[Pair, ...] = ()
    part_groups: tuple[tuple[int, ...], ...] = ()

    @property
    def num_keypoints(self) -> int:
        return len(self.names)

    @property
    def num_extended(self) -> int:
        return len(self.names) + len(self.midpoints)

    @property
    def num_dense(self) -> int:
        return 10 * len(self.edges)

    def edge_index(self, pair: Pair) -> int:
        """Index of the edge joining ``pair`` (either direction)."""
        a, b = pair
        for k, e in enumerate(self.edges):
            if e in ((a, b), (b, a)):
                return k
        raise ValueError(f"{self.category}: no skeleton edge {pair}")


def _edges(spec: str) -> tuple[Pair, ...]:
    return tuple(tuple(int(v) for v in e.split("-")) for e in spec.split())  # type: ignore


_SCHEMAS = {
    "chair": KeypointSchema(
        "chair",
        ("leg_lower_left", "leg_lower_right", "leg_upper_right", "leg_upper_left",
         "seat_lower_left", "seat_lower_right", "seat_upper_right", "seat_upper_left",
         "back_upper_left", "back_upper_right"),
        ((4, 5), (5, 6), (6, 7), (7, 4)),
        _edges("4-0 5-1 6-2 7-3 4-5 5-6 6-7 7-4 7-8 8-9 9-6 10-12 11-13"),
        (4, 5, 6, 7),
        floor_edges=_edges("4-0 5-1 6-2 7-3"),
        back_quad=(7, 8, 9, 6),
        behind_back_edges=_edges("4-5 5-6 7-4 10-12 11-13 4-0 5-1"),
        part_groups=((0, 1, 2, 3), (4, 5, 6, 7), (8, 9)),
    ),
    "sofa": KeypointSchema(
        "sofa",
        ("left_bottom_back", "front_bottom_left", "seat_top_left", "seat_bottom_left",
         "left_arm_back_top", "left_arm_front_top", "top_left_corner", "right_bottom_back",
         "front_bottom_right", "seat_top_right", "seat_bottom_right", "right_arm_back_top",
         "right_arm_front_top", "top_right_corner"),
        ((1, 8), (3, 10), (2, 9), (6, 13)),
        _edges("3-1 10-8 11-7 4-0 3-10 10-9 9-2 2-3 2-6 6-13 13-9 15-14 6-4 4-5 5-3 13-11 "
               "11-12 12-10 0-1 1-8 8-7 7-0 15-16 16-17"),
        (3, 10, 9, 2),
        floor_edges=_edges("3-1 10-8 11-7 4-0 0-1 1-8 8-7 7-0 15-14"),
        back_quad=(2, 6, 13, 9),
        behind_back_edges=_edges("3-10 10-9 2-3 15-16 5-3 12-10 3-1 10-8 1-8 15-14"),
        part_groups=((0, 1, 7, 8), (2, 3, 9, 10), (4, 5, 11, 12), (6, 13)),
    ),
    "bed": KeypointSchema(
        "bed",
        ("frame_back1", "frame_front1", "mattress4", "mattress1", "bedpost_top4",
         "frame_back2", "frame_front2", "mattress3", "mattress2", "bedpost_top3"),
        ((3, 8), (7, 8), (7, 2), (2, 3), (0, 1), (1, 6), (5, 6)),
        _edges("3-1 8-6 7-5 2-0 3-8 8-7 7-2 2-3 2-4 4-9 9-7 13-14 10-15 11-16 0-1 1-6 6-5 5-0 "
               "10-12 11-13"),
        (3, 8, 7, 2),
        floor_edges=_edges("3-1 8-6 7-5 2-0 0-1 1-6 6-5 5-0 13-14 10-15 11-16"),
        back_quad=(2, 4, 9, 7),
        behind_back_edges=_edges("3-8 8-7 2-3 10-12 11-13 3-1 8-6 1-6 0-1 6-5 13-14 10-15 "
                                 "11-16"),
        part_groups=((0, 1, 5, 6), (2, 3, 7, 8), (4, 9)),
    ),
    "table": KeypointSchema(
        "table",
        ("top_lower_left", "top_upper_left", "top_upper_right", "top_lower_right",
         "leg_lower_left", "leg_upper_left", "leg_upper_right", "leg_lower_right"),
        ((0, 1), (1, 2), (2, 3), (0, 3)),
        _edges("0-4 3-7 2-6 1-5 0-3 3-2 2-1 1-0 8-10 9-11"),
        (0, 3, 2, 1),
        floor_edges=_edges("0-4 3-7 2-6 1-5"),
        part_groups=((0, 1, 2, 3), (4, 5, 6, 7)),
    ),
}

# Signed image-space area (x right, y down) of a face's corners, in the orders above, has
# this sign when the face's top (seat) or front (backrest) is towards the camera. Pinned by
# tests against the shipped anchors projected through ``geometry``.
SEAT_TOP_SIGN = -1.0
BACK_FRONT_SIGN = 1.0


def get_schema(category: str) -> KeypointSchema:
    """The schema of ``category``, built in or registered (``mvkp_jax.user_category``);
    ValueError listing the valid names otherwise."""
    if category not in _SCHEMAS:
        from mvkp_jax.user_category import registry  # lazy: user categories (README)

        found = registry.find_schema(category)
        if found is not None:
            return found
        raise ValueError(f"unknown category {category!r}; valid: {', '.join(CATEGORIES)}")
    return _SCHEMAS[category]


def left_right_partners(points: ArrayLike, *, tolerance: float = 0.15) -> np.ndarray:
    """Each keypoint's mirror copy across the object's plane of symmetry (z = 0 in the
    template frame, where "left" is +z): the keypoint nearest to it with z negated, itself
    for a point on the plane.

    Args:
      points: (N, 3) template keypoints, centred, bounding-box diagonal about 1.
      tolerance: largest distance between a mirrored point and its partner (the shipped
        sofa anchors' front arm corners sit 0.1 from their mirrored partners).
    Returns:
      (N,) int indices, an involution.
    Raises:
      ValueError: a point has no partner within ``tolerance`` (the keypoints are not
        left-right symmetric), or two points claim one partner.
    """
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3); got {p.shape}")
    mirrored = p * np.array([1.0, 1.0, -1.0])
    dist = np.linalg.norm(mirrored[:, None] - p[None], axis=-1)     # (N, N)
    partners = np.argmin(dist, axis=1)
    far = dist[np.arange(len(p)), partners] > tolerance
    if far.any():
        raise ValueError(f"keypoints {np.flatnonzero(far).tolist()} have no mirror copy within "
                         f"{tolerance}: the keypoints are not left-right symmetric")
    if not np.array_equal(partners[partners], np.arange(len(p))):
        raise ValueError("mirror partners are not one-to-one: the keypoints are too close "
                         "together for the tolerance")
    return partners


def _check_points(schema: KeypointSchema, points: ArrayLike, name: str = "points") -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 2 or p.shape[-2] != schema.num_keypoints:
        raise ValueError(f"{name} must have shape (..., {schema.num_keypoints}, D) for "
                         f"{schema.category}; got {p.shape}")
    return p


def extend_with_midpoints(schema: KeypointSchema, points: ArrayLike) -> np.ndarray:
    """Append the schema's midpoints: (..., N, D) -> (..., N + M, D)."""
    p = _check_points(schema, points)
    idx = np.asarray(schema.midpoints)
    mids = 0.5 * (p[..., idx[:, 0], :] + p[..., idx[:, 1], :])
    return np.concatenate([p, mids], axis=-2)


def _extend_visible(schema: KeypointSchema, visible: np.ndarray) -> np.ndarray:
    idx = np.asarray(schema.midpoints)
    return np.concatenate([visible, visible[..., idx[:, 0]] & visible[..., idx[:, 1]]], -1)


def densify(
    schema: KeypointSchema,
    points: ArrayLike,
    visible: ArrayLike | None = None,
    points_per_edge: int = 10,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Sample ``points_per_edge`` points along every skeleton edge, endpoints included.

    Args:
      schema: the class schema.
      points: (..., N, D) sparse points (D = 2 pixels or 3 model coordinates).
      visible: optional (..., N) bool; a dense point is valid iff both edge ends are
        (a midpoint is valid iff both its parents are).
      points_per_edge: samples per edge (10 in the paper).
    Returns:
      dense (..., E * points_per_edge, D) with point ``points_per_edge * edge + j``, and
      dense validity (..., E * points_per_edge) or None.
    """
    if points_per_edge < 2:
        raise ValueError(f"points_per_edge must be >= 2; got {points_per_edge}")
    ext = extend_with_midpoints(schema, points)
    e = np.asarray(schema.edges)
    t = np.linspace(0.0, 1.0, points_per_edge)[:, None]
    a, b = ext[..., e[:, 0], None, :], ext[..., e[:, 1], None, :]  # (..., E, 1, D)
    dense = a + t * (b - a)
    dense = dense.reshape(dense.shape[:-3] + (-1, dense.shape[-1]))
    if visible is None:
        return dense, None
    v = np.asarray(visible, dtype=bool)
    if v.shape != ext.shape[:-2] + (schema.num_keypoints,):
        raise ValueError(f"visible must have shape {ext.shape[:-2] + (schema.num_keypoints,)}; "
                         f"got {v.shape}")
    ve = _extend_visible(schema, v)
    edge_ok = ve[..., e[:, 0]] & ve[..., e[:, 1]]
    return dense, np.repeat(edge_ok, points_per_edge, axis=-1)


def signed_area(polygon: ArrayLike) -> float:
    """Shoelace signed area of a (K, 2) image polygon (x right, y down)."""
    p = np.asarray(polygon, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _inside(polygon: np.ndarray, xy: np.ndarray, margin: float) -> np.ndarray:
    """Points (P, 2) strictly inside ``polygon`` (K, 2) by more than ``margin`` pixels."""
    contour = polygon.astype(np.float32).reshape(-1, 1, 2)
    dist = [cv2.pointPolygonTest(contour, (float(x), float(y)), True) for x, y in xy]
    return np.asarray(dist) > margin


def _drop_inside(
    schema: KeypointSchema, keep: np.ndarray, dense_xy: np.ndarray, ext_xy: np.ndarray,
    ext_ok: np.ndarray, quad: tuple[int, ...], sign: float, edges: tuple[Pair, ...],
    margin: float,
) -> None:
    """In place: clear ``keep`` on ``edges`` inside ``quad`` when it shows side ``sign``."""
    poly = ext_xy[list(quad)]
    if not ext_ok[list(quad)].all() or signed_area(poly) * sign <= 0:
        return
    ppe = dense_xy.shape[0] // len(schema.edges)
    for pair in edges:
        k = schema.edge_index(pair)
        sl = slice(ppe * k, ppe * (k + 1))
        keep[sl] &= ~_inside(poly, dense_xy[sl], margin)


def prune_real_points(
    schema: KeypointSchema,
    dense_xy: ArrayLike,
    dense_valid: ArrayLike,
    sparse_xy: ArrayLike,
    sparse_valid: ArrayLike,
    *,
    margin: float = 1.0,
) -> np.ndarray:
    """Drop dense points of a real image that the object itself probably hides.

    Real annotations have no depth, so occlusion is read from 2D: a face (the seat quad,
    the backrest quad) whose corners are all annotated hides the dense points of some
    edges that project strictly inside it (by more than ``margin`` pixels), depending on
    which side of the face is towards the camera, read from the sign of its image area:

    * seat seen from above: ``schema.floor_edges`` (legs and floor frame) are hidden;
    * backrest seen from behind: ``schema.behind_back_edges`` (seat, front legs) are hidden.

    The authors' exact rules are in their supplement (not available); these follow the
    paper's "pruning based on seat presence, self-occlusion".

    Args:
      schema: the class schema.
      dense_xy: (D, 2) dense points (``densify`` of ``sparse_xy``).
      dense_valid: (D,) bool.
      sparse_xy: (N, 2) sparse keypoints.
      sparse_valid: (N,) bool.
      margin: pixels a point must be inside a face to be dropped.
    Returns:
      (D,) bool: ``dense_valid`` with the hidden points removed.
    """
    dxy = np.asarray(dense_xy, dtype=np.float64)
    keep = np.asarray(dense_valid, dtype=bool).copy()
    if dxy.shape != (schema.num_dense, 2) or keep.shape != (schema.num_dense,):
        raise ValueError(f"dense_xy/dense_valid must be ({schema.num_dense}, 2)/"
                         f"({schema.num_dense},); got {dxy.shape}/{keep.shape}")
    ext_xy = extend_with_midpoints(schema, sparse_xy)
    ext_ok = _extend_visible(schema, np.asarray(sparse_valid, dtype=bool))
    _drop_inside(schema, keep, dxy, ext_xy, ext_ok, schema.seat_quad, SEAT_TOP_SIGN,
                 schema.floor_edges, margin)
    if schema.back_quad is not None:
        _drop_inside(schema, keep, dxy, ext_xy, ext_ok, schema.back_quad, -BACK_FRONT_SIGN,
                     schema.behind_back_edges, margin)
    return keep


def visible_by_depth(
    points_cam_depth: ArrayLike,
    pixels: ArrayLike,
    depth_map: ArrayLike,
    tol: float = 0.01,
    slope: bool = True,
    max_step: float = 0.1,
) -> np.ndarray:
    """Visibility of projected points from a rendered depth buffer.

    A point is visible when it lies inside the image, in front of the camera and not more
    than ``tol`` behind the surface seen at its pixel. Background pixels (depth 0) hide
    nothing. The buffer holds the surface depth at the pixel *centre*; with ``slope`` it is
    extrapolated to the point's exact sub-pixel position along the local depth gradient
    (central differences, one-sided next to a jump: neighbours differing by more than
    ``max_step`` or background are a different surface). Measured against exact ray casting
    this beat both a plain 1-pixel test and a tolerance widened by the largest neighbour
    step, which lets points on thin parts show through (tests/test_render.py).

    Args:
      points_cam_depth: (N,) depth along the optical axis (``geometry.project_points``).
      pixels: (N, 2) (u, v) pixel coordinates, pixel centres at +0.5.
      depth_map: (H, W) rendered depth, 0 = background.
      tol: absolute tolerance in scene units (1 cm for a unit-diagonal object at 3 m).
      slope: extrapolate the surface along its local gradient.
      max_step: largest depth difference between neighbouring pixels of one surface.
    Returns:
      (N,) bool.
    """
    z = np.asarray(points_cam_depth, dtype=np.float64)
    uv = np.asarray(pixels, dtype=np.float64)
    buf = np.asarray(depth_map, dtype=np.float64)
    if uv.shape != z.shape + (2,) or z.ndim != 1 or buf.ndim != 2:
        raise ValueError(f"need points_cam_depth (N,), pixels (N, 2), depth_map (H, W); got "
                         f"{z.shape}, {uv.shape}, {buf.shape}")
    h, w = buf.shape
    finite = np.all(np.isfinite(uv), axis=1) & np.isfinite(z)
    col = np.floor(np.where(finite, uv[:, 0], -1)).astype(np.int64)
    row = np.floor(np.where(finite, uv[:, 1], -1)).astype(np.int64)
    inside = finite & (col >= 0) & (col < w) & (row >= 0) & (row < h) & (z > 0)
    c, r = np.clip(col, 0, w - 1), np.clip(row, 0, h - 1)
    surface = buf[r, c]
    if slope:
        pad = np.pad(buf, 1)  # zero border = background
        centre = surface > 0

        def gradient(dr: int, dc: int) -> np.ndarray:
            before, after = pad[r + 1 - dr, c + 1 - dc], pad[r + 1 + dr, c + 1 + dc]
            ok_b = centre & (before > 0) & (np.abs(before - surface) < max_step)
            ok_a = centre & (after > 0) & (np.abs(after - surface) < max_step)
            return np.where(ok_a & ok_b, (after - before) / 2,
                            np.where(ok_a, after - surface, np.where(ok_b, surface - before, 0.0)))

        du = np.where(inside, uv[:, 0] - c - 0.5, 0.0)
        dv = np.where(inside, uv[:, 1] - r - 0.5, 0.0)
        surface = np.where(centre, surface + gradient(0, 1) * du + gradient(1, 0) * dv, 0.0)
    return inside & ((surface == 0) | (z <= surface + tol))
