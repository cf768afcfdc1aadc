"""Procedural tables: rectangular, round or oval tops of varied thickness on four legs
(round/square/tapered, optional apron, shelf and H or box stretchers), two trestles, a
pedestal or two slab sides (trestle and pedestal tables are the held-out styles).

Working units are metres; floor at y = 0, front toward +x, length along z. Keypoints
(docs/method.md section 4, left = +z): top corners 0 lower_left (+x, +z), 1 upper_left
(-x, +z), 2 upper_right, 3 lower_right; feet 4-7 in the same order. On a round or oval
top the corners are the rim points at 45 degrees.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mvkp_jax.shapes import materials, parts, styles
from mvkp_jax.shapes.instance import ShapeInstance, finalize

TOP_SHAPES = ("rectangular", "round", "oval")
# Trestle and pedestal tables only in the out-of-family test split.
STYLE = styles.StyleAxis("support", ("legs", "trestle", "pedestal", "panels"),
                         (0.55, 0.12, 0.18, 0.15), ("pedestal", "trestle"))
LEG_STYLES = ("round", "square", "tapered_round", "tapered_square")
# (sx, sz) for keypoint order lower_left, upper_left, upper_right, lower_right.
CORNER_SIGNS = ((1, 1), (-1, 1), (-1, -1), (1, -1))

TEMPLATE_PARAMS: dict[str, Any] = {
    "top_shape": "rectangular", "length": 1.2, "depth_ratio": 0.585, "height": 0.5,
    "top_thickness": 0.04, "support": "legs", "leg_style": "square", "leg_radius": 0.025,
    "leg_taper": 1.0, "leg_inset": 0.0, "apron": True, "apron_height": 0.08, "shelf": False,
    "trestle_width": 0.06, "pedestal_reach": 0.0, "panel_thickness": 0.03,
    "modesty_panel": False,
    "top_color": [0.5, 0.33, 0.2, 1.0], "leg_color": [0.45, 0.3, 0.18, 1.0],
}


def sample_params(rng: np.random.Generator, held_out: bool | None = None
                  ) -> dict[str, Any]:
    """Draw one table's parameters (plain Python values).

    ``held_out``: which styles, see ``StyleAxis.pick``.
    """
    u = rng.uniform
    top_shape = str(rng.choice(TOP_SHAPES, p=[0.6, 0.2, 0.2]))
    support = STYLE.pick(rng, held_out)
    coffee = rng.random() < 0.25
    length = u(0.6, 1.2) if top_shape == "round" or support == "pedestal" else u(0.7, 2.0)
    ratio = 1.0 if top_shape == "round" else u(0.45, 0.9)
    leg_style = str(rng.choice(LEG_STYLES))
    top_mat, top = materials.random_finish(rng, ("wood", "paint"), (0.75, 0.25))
    legs = top if rng.random() < 0.5 else materials.random_finish(
        rng, ("wood", "metal", "paint"))[1]
    return {
        "top_shape": top_shape, "length": length, "depth_ratio": ratio,
        "height": u(0.38, 0.5) if coffee else u(0.68, 0.8), "top_thickness": u(0.015, 0.07),
        "support": support, "leg_style": leg_style, "leg_radius": u(0.015, 0.04),
        "leg_taper": u(0.45, 0.8) if leg_style.startswith("tapered") else 1.0,
        "leg_inset": u(0.0, 0.12), "apron": bool(top_shape == "rectangular" and rng.random() < 0.5),
        "apron_height": u(0.04, 0.12), "shelf": bool(coffee and rng.random() < 0.4),
        "trestle_width": u(0.04, 0.1), "pedestal_reach": u(0.2, 0.35),
        "panel_thickness": u(0.02, 0.06), "modesty_panel": bool(rng.random() < 0.5),
        "top_material": top_mat, "top_color": top.tolist(), "leg_color": legs.tolist(),
        "stretchers": str(rng.choice(["none", "h", "box"], p=[0.6, 0.2, 0.2])),
        "stretcher_height": u(0.12, 0.3),
    }


def _top(p: dict[str, Any]) -> tuple[Any, np.ndarray, float, float]:
    """The top, its corner keypoints (4, 3) and the half extents (x, z) legs fit under."""
    rz = p["length"] / 2
    rx = rz * p["depth_ratio"]
    h, t = p["height"], p["top_thickness"]
    rng = np.random.default_rng(0)
    signs = np.array(CORNER_SIGNS, float)
    if p["top_shape"] == "rectangular":
        mesh = parts.box([-rx, h - t, -rz], [rx, h, rz], p["top_color"], rng)
        corners = np.stack([signs[:, 0] * rx, np.full(4, h), signs[:, 1] * rz], -1)
        return mesh, corners, rx, rz
    mesh = parts.elliptic_slab([0, 0, 0], rx, rz, h - t, h, p["top_color"], rng=rng)
    c = np.sqrt(0.5)
    corners = np.stack([signs[:, 0] * rx * c, np.full(4, h), signs[:, 1] * rz * c], -1)
    # Legs go under the inscribed rectangle of the ellipse.
    return mesh, corners, rx * c, rz * c


def _legs(p: dict[str, Any], hx: float, hz: float, y_under: float) -> tuple[list, np.ndarray]:
    col, r = p["leg_color"], p["leg_radius"]
    rng = np.random.default_rng(1)
    out, feet = [], []
    if p["support"] == "legs":
        square = p["leg_style"] in ("square", "tapered_square")
        for sx, sz in CORNER_SIGNS:
            x, z = sx * (hx - p["leg_inset"] - r), sz * (hz - p["leg_inset"] - r)
            foot = np.array([x, 0.0, z])
            out.append(parts.leg(foot, [x, y_under + 0.005, z], r * p["leg_taper"], r, col,
                                 square=square, rng=rng))
            feet.append(foot)
        fx, fz = hx - p["leg_inset"] - r, hz - p["leg_inset"] - r
        if p["apron"]:
            a = p["apron_height"]
            for lo, hi in (([fx - 0.02, y_under - a, -fz], [fx, y_under + 0.002, fz]),
                           ([-fx, y_under - a, -fz], [-fx + 0.02, y_under + 0.002, fz]),
                           ([-fx, y_under - a, fz - 0.02], [fx, y_under + 0.002, fz]),
                           ([-fx, y_under - a, -fz], [fx, y_under + 0.002, -fz + 0.02])):
                out.append(parts.box(lo, hi, col, rng))
        kind = p.get("stretchers", "none")
        if kind != "none" and not p["shelf"]:
            # H: a rail along each short side joined by one along the length; box: all four.
            y, rr = p["stretcher_height"] * y_under, 0.5 * r
            feet_at = {(sx, sz): np.array([sx * fx, y, sz * fz]) for sx, sz in CORNER_SIGNS}
            for sz in (1, -1):
                out.append(parts.cylinder(feet_at[(1, sz)], feet_at[(-1, sz)], rr, col,
                                          rng=rng))
            if kind == "box":
                for sx in (1, -1):
                    out.append(parts.cylinder(feet_at[(sx, 1)], feet_at[(sx, -1)], rr, col,
                                              rng=rng))
            else:
                out.append(parts.cylinder([0.0, y, fz], [0.0, y, -fz], rr, col, rng=rng))
        if p["shelf"]:
            y = 0.3 * y_under
            out.append(parts.box([-fx - r * 0.5, y, -fz - r * 0.5], [fx + r * 0.5, y + 0.02,
                                                                      fz + r * 0.5],
                                 p["top_color"], rng))
        return out, np.array(feet)
    if p["support"] == "trestle":
        tw = p["trestle_width"]
        fx = 0.85 * hx
        zs = hz - p["leg_inset"] - tw
        for sz in (1, -1):
            z = sz * zs
            out.append(parts.box([-fx, 0.0, z - tw / 2], [fx, 0.06, z + tw / 2], col, rng))
            out.append(parts.box([-0.25 * fx, 0.05, z - tw / 2 + 0.005],
                                 [0.25 * fx, y_under + 0.005, z + tw / 2 - 0.005], col, rng))
        out.append(parts.box([-0.04, 0.45 * y_under, -zs], [0.04, 0.45 * y_under + 0.08, zs],
                             col, rng))
        feet = [np.array([sx * fx, 0.0, sz * zs]) for sx, sz in CORNER_SIGNS]
        return out, np.array(feet)
    if p["support"] == "panels":
        fx, zs, pt = hx - 0.5 * p["leg_inset"], hz - 0.5 * p["leg_inset"], p["panel_thickness"]
        for sz in (1, -1):
            out.append(parts.box([-fx, 0.0, min(sz * zs, sz * (zs - pt))],
                                 [fx, y_under + 0.005, max(sz * zs, sz * (zs - pt))], col, rng))
        if p["modesty_panel"]:
            out.append(parts.box([-0.6 * fx - 0.02, 0.5 * y_under, -zs + pt - 0.005],
                                 [-0.6 * fx, y_under + 0.003, zs - pt + 0.005], col, rng))
        feet = [np.array([sx * fx, 0.0, sz * zs]) for sx, sz in CORNER_SIGNS]
        return out, np.array(feet)
    reach = min(p["pedestal_reach"], 0.9 * min(hx, hz) * np.sqrt(2))
    out.append(parts.cylinder([0, 0.03, 0], [0, y_under + 0.005, 0], 0.04 + 0.5 * r, col, rng=rng))
    for sx, sz in CORNER_SIGNS:
        f = np.array([sx * reach / np.sqrt(2), 0.0, sz * reach / np.sqrt(2)])
        # A flat pad under each spoke keeps the foot keypoint at the lowest point.
        out.append(parts.cylinder(f, f + [0, 0.03, 0], 0.03, col, rng=rng))
        out.append(parts.leg(f + [0, 0.025, 0], [0.0, 0.07, 0.0], 0.02, 0.035, col,
                             square=True, rng=rng))
        feet.append(f)
    return out, np.array(feet)


def build(p: dict[str, Any]) -> ShapeInstance:
    """Build the table described by ``p`` (from ``sample_params``)."""
    top, corners, hx, hz = _top(p)
    legs, feet = _legs(p, hx, hz, p["height"] - p["top_thickness"])
    return finalize("table", [top, *legs], np.concatenate([corners, feet]), p)
