"""The skeleton and part groups of a user category's keypoints.

The paper's proxy-dense supervision samples 10 points along every skeleton edge and takes
them to lie on the object (``keypoints.densify``), so a user category's edges are only the
segments between keypoints that run on the surface: every one of ``EDGE_SAMPLES`` points
along it within ``EDGE_TOL`` of the mesh. Each keypoint keeps its ``EDGE_NEIGHBOURS``
nearest such partners (both directions), so the skeleton follows the parts. The midpoints
are those of the longest on-surface edges (at most ``MAX_MIDPOINTS``; the schema needs one).

Part groups (``KeypointSchema.part_groups``: points that look alike and differ only by
where they sit) are the orbits of the keypoints under the mesh's symmetries: the left-right
and front-back mirrors and the turns about the up axis (``shapes.symmetry`` order; a surface
of revolution: points at the same height and distance from the axis).
"""

from __future__ import annotations

import numpy as np
import trimesh

EDGE_SAMPLES = 11
EDGE_TOL = 0.02  # bounding-box diagonals
EDGE_NEIGHBOURS = 3
MAX_MIDPOINTS = 4
ORBIT_TOL = 0.03

Pair = tuple[int, int]


def on_surface_segments(mesh: trimesh.Trimesh, points: np.ndarray, tol: float = EDGE_TOL
                        ) -> list[Pair]:
    """All pairs (i < j) of ``points`` (N, 3) whose segment lies on ``mesh``'s surface."""
    p = np.asarray(points, float)
    n = len(p)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    if not pairs:
        return []
    t = np.linspace(0.0, 1.0, EDGE_SAMPLES)[None, :, None]
    a = p[[i for i, _ in pairs]][:, None]
    b = p[[j for _, j in pairs]][:, None]
    samples = (a + t * (b - a)).reshape(-1, 3)
    _, dist, _ = trimesh.proximity.closest_point(mesh, samples)
    ok = dist.reshape(len(pairs), EDGE_SAMPLES).max(axis=1) <= tol
    return [pr for pr, good in zip(pairs, ok) if good]


def skeleton(mesh: trimesh.Trimesh, points: np.ndarray
             ) -> tuple[tuple[Pair, ...], tuple[Pair, ...]]:
    """(midpoints, edges) over ``points`` (N, 3) (module docstring); edges over the sparse
    indices, at least one (the closest pair when no segment runs on the surface)."""
    p = np.asarray(points, float)
    good = on_surface_segments(mesh, p)
    length = {pr: float(np.linalg.norm(p[pr[0]] - p[pr[1]])) for pr in good}
    keep: set[Pair] = set()
    for i in range(len(p)):
        mine = sorted((pr for pr in good if i in pr), key=lambda pr: (length[pr], pr))
        keep.update(mine[:EDGE_NEIGHBOURS])
    if not keep:
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        keep.add((int(min(i, j)), int(max(i, j))))
        length = {next(iter(keep)): float(d[i, j])}
    edges = tuple(sorted(keep))
    by_length = sorted(edges, key=lambda pr: (-length.get(pr, 0.0), pr))
    midpoints = tuple(sorted(by_length[:MAX_MIDPOINTS]))
    return midpoints, edges


def _transforms(left_right: bool, front_back: bool, order: int) -> list:
    out = []
    if left_right:
        out.append(lambda q: q * [1.0, 1.0, -1.0])
    if front_back:
        out.append(lambda q: q * [-1.0, 1.0, 1.0])
    if order >= 2:
        a = 2 * np.pi / order
        c, s = np.cos(a), np.sin(a)
        out.append(lambda q: np.stack([c * q[:, 0] + s * q[:, 2], q[:, 1],
                                       -s * q[:, 0] + c * q[:, 2]], -1))
    return out


def part_groups(points: np.ndarray, *, left_right: bool, front_back: bool, order: int
                ) -> tuple[tuple[int, ...], ...]:
    """The orbits of ``points`` (N, 3) (project frame) under the given symmetries; every
    point is in exactly one group. ``order``: ``azimuth_symmetry_order`` (0: continuous)."""
    p = np.asarray(points, float)
    parent = list(range(len(p)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def join(i: int, j: int) -> None:
        parent[find(i)] = find(j)

    for f in _transforms(left_right, front_back, order):
        moved = f(p)
        d = np.linalg.norm(moved[:, None] - p[None], axis=-1)
        for i in range(len(p)):
            j = int(np.argmin(d[i]))
            if d[i, j] < ORBIT_TOL:
                join(i, j)
    if order == 0:  # revolution: same height, same radius
        r = np.hypot(p[:, 0], p[:, 2])
        for i in range(len(p)):
            for j in range(i + 1, len(p)):
                if abs(p[i, 1] - p[j, 1]) < ORBIT_TOL and abs(r[i] - r[j]) < ORBIT_TOL:
                    join(i, j)
    groups: dict[int, list[int]] = {}
    for i in range(len(p)):
        groups.setdefault(find(i), []).append(i)
    return tuple(sorted(tuple(g) for g in groups.values()))
