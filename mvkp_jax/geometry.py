"""Pose angles, rotations, cameras, projection and angle bins: the one source of truth.

Convention (docs/method.md section 6, Pascal3D+):

* Angles are in degrees: azimuth ``a``, elevation ``e``, tilt (in-plane rotation) ``theta``.
* Object frame (ShapeNetCore v1, as the templates use it): +y up, the object's front toward
  +x, +z toward the side whose keypoints are named "left".
* The camera sits at ``eye = d * (cos e cos a, sin e, -cos e sin a)`` looking at the origin
  with +y up, then rolls about its optical axis so that a positive tilt turns the object
  counter-clockwise on screen. Azimuth 0 sees the front; azimuth 90 puts the camera at -z.
* Camera coordinates are OpenGL's: x right, y up, the camera looks along -z. Pixels have
  u to the right and v down.

``rotation_matrix`` returns Pascal3D+'s world-to-camera rotation
``R = Rz(theta) Rx(e - 90) Rz(-a)`` in Pascal3D+'s object frame (z up, front toward -y).
``SHAPENET_TO_PASCAL`` maps ShapeNet coordinates into that frame, so the rotation that takes
ShapeNet object points into camera coordinates is ``rotation_matrix(...) @ SHAPENET_TO_PASCAL``.
Geodesic distances between poses do not depend on which of the two frames is used.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

# Rows: Pascal x = -z_shapenet, Pascal y = -x_shapenet, Pascal z = y_shapenet.
SHAPENET_TO_PASCAL = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _check_finite(name: str, value: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name} must be finite; got non-finite values in {value!r}")
    return value


def _as_degrees(name: str, value: ArrayLike) -> np.ndarray:
    return _check_finite(name, np.asarray(value, dtype=np.float64))


def rot_x(angle_rad: ArrayLike) -> np.ndarray:
    """Rotation about x by ``angle_rad`` (radians, broadcasting) -> (..., 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(np.shape(c) + (3, 3))


def rot_y(angle_rad: ArrayLike) -> np.ndarray:
    """Rotation about y by ``angle_rad`` (radians, broadcasting) -> (..., 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(np.shape(c) + (3, 3))


def rot_z(angle_rad: ArrayLike) -> np.ndarray:
    """Rotation about z by ``angle_rad`` (radians, broadcasting) -> (..., 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(np.shape(c) + (3, 3))


def rotation_matrix(azimuth: ArrayLike, elevation: ArrayLike, tilt: ArrayLike) -> np.ndarray:
    """Pascal3D+ world-to-camera rotation ``Rz(tilt) Rx(elevation - 90) Rz(-azimuth)``.

    Args:
      azimuth, elevation, tilt: degrees, any broadcastable shapes.
    Returns:
      (..., 3, 3) rotations in Pascal3D+'s object frame.
    """
    a = np.deg2rad(_as_degrees("azimuth", azimuth))
    e = np.deg2rad(_as_degrees("elevation", elevation))
    t = np.deg2rad(_as_degrees("tilt", tilt))
    a, e, t = np.broadcast_arrays(a, e, t)
    return rot_z(t) @ rot_x(e - np.pi / 2) @ rot_z(-a)


def object_to_camera_rotation(
    azimuth: ArrayLike, elevation: ArrayLike, tilt: ArrayLike
) -> np.ndarray:
    """Rotation taking ShapeNet-frame object points to OpenGL camera axes: (..., 3, 3)."""
    return rotation_matrix(azimuth, elevation, tilt) @ SHAPENET_TO_PASCAL


def angles_from_rotation(rotation: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of ``rotation_matrix``: (..., 3, 3) -> (azimuth, elevation, tilt) in degrees.

    Azimuth in [0, 360), elevation in [-90, 90], tilt in (-180, 180]. At elevation +-90 the
    split between azimuth and tilt is not unique; azimuth is then set to 0.
    """
    r = np.asarray(rotation, dtype=np.float64)
    # With beta = 90 - e in [0, 180] and c = -a, row 2 of R is
    # (-sin beta sin c, -sin beta cos c, cos beta) and column 2 is
    # (-sin t sin beta, cos t sin beta, cos beta).
    beta = np.arccos(np.clip(r[..., 2, 2], -1.0, 1.0))
    degenerate = np.sin(beta) < 1e-9
    c = np.arctan2(-r[..., 2, 0], -r[..., 2, 1])
    t = np.arctan2(-r[..., 0, 2], r[..., 1, 2])
    # On a pole only a + t is defined: put all of it in the tilt.
    c = np.where(degenerate, 0.0, c)
    t = np.where(degenerate, np.arctan2(r[..., 1, 0], r[..., 0, 0]), t)
    elevation = 90.0 - np.rad2deg(beta)
    azimuth = wrap_azimuth(-np.rad2deg(c))
    tilt = wrap_degrees(np.rad2deg(t))
    return azimuth, elevation, tilt


# The image mirrored left-right (u -> W - u) shows a left-right symmetric object at
# (-azimuth, elevation, -tilt): with M = diag(-1, 1, 1), which mirrors camera x and Pascal3D+
# object x (the left-right axis), M R(a, e, t) M = R(-a, e, -t) (tests/test_test_time_flip.py).
MIRROR_SIGNS = (-1.0, 1.0, -1.0)


def mirror_angles(angles: ArrayLike) -> np.ndarray:
    """(..., 3) degrees (azimuth, elevation, tilt) -> the pose of the mirrored image:
    (-azimuth mod 360, elevation, -tilt), for objects symmetric about their left-right plane."""
    a = _check_finite("angles", np.asarray(angles, np.float64))
    if a.shape[-1:] != (3,):
        raise ValueError(f"angles must have shape (..., 3); got {a.shape}")
    out = a * np.asarray(MIRROR_SIGNS)
    out[..., 0] = wrap_azimuth(out[..., 0])
    return out


def wrap_azimuth(azimuth: ArrayLike, xp: Any = np) -> Any:
    """Degrees into [0, 360), with ``xp`` NumPy or ``jax.numpy`` (traceable under jit)."""
    a = xp.mod(azimuth, 360.0)
    return xp.where(a >= 360.0, 0.0, a)  # mod(-tiny, 360) rounds to 360


# The symmetry order of a surface of revolution about its up axis
# (``shapes.symmetry.azimuth_symmetry_order``); n > 0 is the n-fold turn, 1 none.
CONTINUOUS_SYMMETRY = 0
CONTINUOUS_SYMMETRY_STEP_DEG = 1.0


def azimuth_symmetry_offsets(order: int) -> np.ndarray:
    """The azimuth offsets (K,) degrees, 0 first, that leave a model of rotational symmetry
    ``order`` about its up axis looking the same: 360 k / n for n > 0, and every
    ``CONTINUOUS_SYMMETRY_STEP_DEG`` (so within 0.5 degrees of any azimuth) for
    ``CONTINUOUS_SYMMETRY``. A turn by phi about the up axis maps pose (a, e, t) to
    (a - phi, e, t): ``R(a, e, t) Rz(phi) = R(a - phi, e, t)``."""
    order = int(order)
    if order < 0:
        raise ValueError(f"a symmetry order is >= 0 (0: continuous); got {order}")
    if order == CONTINUOUS_SYMMETRY:
        return np.arange(0.0, 360.0, CONTINUOUS_SYMMETRY_STEP_DEG)
    return 360.0 * np.arange(order) / order


def wrap_degrees(angle: ArrayLike) -> np.ndarray:
    """Wrap degrees into (-180, 180]."""
    a = np.mod(np.asarray(angle, dtype=np.float64) + 180.0, 360.0) - 180.0
    return np.where(a == -180.0, 180.0, a)


def azimuth_gap(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """The unsigned angle between azimuths ``a`` and ``b`` (degrees, broadcast): in [0, 180]."""
    return np.abs(wrap_degrees(np.asarray(a, np.float64) - np.asarray(b, np.float64)))


def camera_position(azimuth: ArrayLike, elevation: ArrayLike, distance: ArrayLike) -> np.ndarray:
    """Camera centre in the ShapeNet object frame: (..., 3)."""
    a = np.deg2rad(_as_degrees("azimuth", azimuth))
    e = np.deg2rad(_as_degrees("elevation", elevation))
    d = _as_degrees("distance", distance)
    a, e, d = np.broadcast_arrays(a, e, d)
    return np.stack([d * np.cos(e) * np.cos(a), d * np.sin(e), -d * np.cos(e) * np.sin(a)], -1)


def camera_pose(
    azimuth: ArrayLike, elevation: ArrayLike, tilt: ArrayLike, distance: ArrayLike
) -> np.ndarray:
    """Camera-to-object 4x4 pose (OpenGL camera, as pyrender expects): (..., 4, 4)."""
    rot = object_to_camera_rotation(azimuth, elevation, tilt)
    eye = camera_position(azimuth, elevation, distance)
    rot, eye = np.broadcast_arrays(rot, eye[..., None, :])
    pose = np.zeros(rot.shape[:-2] + (4, 4))
    pose[..., :3, :3] = np.swapaxes(rot, -1, -2)
    pose[..., :3, 3] = eye[..., 0, :]
    pose[..., 3, 3] = 1.0
    return pose


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels: focal length and principal point (u, v)."""

    focal: float
    cx: float
    cy: float

    @classmethod
    def centered(cls, focal: float, width: int, height: int) -> "Intrinsics":
        return cls(float(focal), width / 2.0, height / 2.0)


def project_points(
    points: ArrayLike,
    azimuth: ArrayLike,
    elevation: ArrayLike,
    tilt: ArrayLike,
    distance: ArrayLike,
    intrinsics: Intrinsics,
) -> tuple[np.ndarray, np.ndarray]:
    """Project ShapeNet-frame points into a camera at the given viewpoint.

    Args:
      points: (..., N, 3) object points.
      azimuth, elevation, tilt, distance: viewpoint, broadcastable to the batch shape ``...``.
      intrinsics: pinhole camera.
    Returns:
      pixels (..., N, 2) as (u, v) with v pointing down, and depth (..., N) along the
      optical axis (positive in front of the camera).
    """
    pts = _check_finite("points", np.asarray(points, dtype=np.float64))
    if pts.ndim < 2 or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., N, 3); got {pts.shape}")
    rot = object_to_camera_rotation(azimuth, elevation, tilt)
    eye = camera_position(azimuth, elevation, distance)
    cam = np.einsum("...ij,...nj->...ni", rot, pts - eye[..., None, :])
    depth = -cam[..., 2]
    safe = np.where(np.abs(depth) < 1e-12, 1e-12, depth)
    u = intrinsics.cx + intrinsics.focal * cam[..., 0] / safe
    v = intrinsics.cy - intrinsics.focal * cam[..., 1] / safe
    return np.stack([u, v], axis=-1), depth


@dataclasses.dataclass(frozen=True)
class AngleBins:
    """Uniform classification bins for one angle.

    A circular binning covers [low, low + 360) and wraps; a linear one covers [low, high)
    and clips angles outside it into the end bins (the authors' elevation/tilt heads).
    """

    num_bins: int
    low: float
    high: float
    circular: bool

    def __post_init__(self):
        if self.num_bins < 1:
            raise ValueError(f"num_bins must be >= 1, got {self.num_bins}")
        if not self.high > self.low:
            raise ValueError(f"need high > low, got [{self.low}, {self.high})")
        if self.circular and not np.isclose(self.high - self.low, 360.0):
            raise ValueError("a circular binning must span 360 degrees")

    @property
    def width(self) -> float:
        return (self.high - self.low) / self.num_bins

    def encode(self, angle: ArrayLike) -> np.ndarray:
        """Degrees -> int bin indices in [0, num_bins)."""
        a = _as_degrees("angle", angle)
        if self.circular:
            a = np.mod(a - self.low, 360.0)
        else:
            # Wrap into the 360-degree window centred on the binned range, then clip.
            centre = (self.low + self.high) / 2.0
            a = np.mod(a - centre + 180.0, 360.0) - 180.0 + centre - self.low
        idx = np.floor(a / self.width).astype(np.int64)
        return np.clip(idx, 0, self.num_bins - 1)

    def decode(self, bins: ArrayLike) -> np.ndarray:
        """Bin indices (or fractional bin positions) -> degrees at the bin centres."""
        angle = self.low + (np.asarray(bins, dtype=np.float64) + 0.5) * self.width
        return np.mod(angle, 360.0) if self.circular else angle


@dataclasses.dataclass(frozen=True)
class PoseBins:
    """Binnings of azimuth, elevation and tilt for the three classification heads."""

    azimuth: AngleBins
    elevation: AngleBins
    tilt: AngleBins

    @property
    def counts(self) -> tuple[int, int, int]:
        return (self.azimuth.num_bins, self.elevation.num_bins, self.tilt.num_bins)

    def __iter__(self):
        return iter((self.azimuth, self.elevation, self.tilt))


def make_pose_bins(
    counts: Sequence[int] = (360, 90, 50),
    elevation_range: tuple[float, float] = (-45.0, 45.0),
    tilt_range: tuple[float, float] = (-25.0, 25.0),
) -> PoseBins:
    """Bins for (azimuth, elevation, tilt) heads.

    Azimuth is always circular over [0, 360). An elevation or tilt head with 360 bins is
    circular too (Render-for-CNN's 360/360/360); any other count is linear over the given
    range (the authors' 360/90/50 gives one-degree bins on [-45, 45) and [-25, 25)).
    """
    if len(counts) != 3:
        raise ValueError(f"counts must be (azimuth, elevation, tilt); got {counts!r}")
    n_az, n_el, n_tilt = (int(c) for c in counts)

    def head(n: int, rng: tuple[float, float]) -> AngleBins:
        if n == 360:
            return AngleBins(n, 0.0, 360.0, circular=True)
        return AngleBins(n, float(rng[0]), float(rng[1]), circular=False)

    return PoseBins(
        AngleBins(n_az, 0.0, 360.0, circular=True),
        head(n_el, elevation_range),
        head(n_tilt, tilt_range),
    )


def template_view_angles(num_views: int, elevation: float = 10.0) -> np.ndarray:
    """The m fixed template viewpoints ``(360 / m * k, elevation, 0)``: (m, 3) degrees."""
    if num_views < 1:
        raise ValueError(f"num_views must be >= 1, got {num_views}")
    az = 360.0 / num_views * np.arange(num_views)
    return np.stack([az, np.full(num_views, elevation), np.zeros(num_views)], axis=-1)
