"""Procedural sofas: three layouts (a 3-4 seat sofa, a short 2-seat loveseat, an L-shaped
sectional with a chaise on one side), 1-4 seat cushions over a base, optional back
cushions (all separate parts), six arm styles (thin panels, box blocks, rounded, track;
armless and rolled arms are the held-out styles), low or tall backs, flush block feet,
tapered round legs or none.

Working units are metres; floor at y = 0, front toward +x, length along z. Keypoints
(docs/method.md section 4, left = +z): 0 left_bottom_back, 1 front_bottom_left, 2 seat_top_left
(seat back-left), 3 seat_bottom_left (seat front-left), 4 left arm back-top, 5 left arm
front-top, 6 top_left_corner (back top), then 7-13 the same on the right (-z). Without
arms the arm points sit on the base's top outer corners.

A sectional's chaise extends the end seat of one side (``chaise_side``: +1 left, -1 right)
forward by ``chaise_length``, its arm running along the chaise. The keypoints keep their
meaning as corners of each side's outer edge: on the chaise side the front points (1
front bottom, 3 seat front, 5 arm front-top) sit at the chaise's front end, the back
points where they are on any sofa; so the seat quad (3, 10, 9, 2) is a trapezoid and the
left and right points are no longer mirror images.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mvkp_jax.shapes import materials, parts, styles
from mvkp_jax.shapes.instance import ShapeInstance, finalize

# 2: layouts (loveseat, sectional), cushions and more arm styles (``shapes.Family.version``).
GENERATOR_VERSION = 2

# Armless and rolled-arm sofas only in the out-of-family test split.
STYLE = styles.StyleAxis("arm_style", ("none", "thin", "box", "rounded", "track", "rolled"),
                         (0.1, 0.14, 0.22, 0.2, 0.2, 0.14), ("none", "rolled"))
LAYOUTS = ("sofa", "loveseat", "sectional")
# Arm width range (m) per arm style.
_ARM_WIDTH = {"none": (0.0, 0.0), "thin": (0.03, 0.07), "box": (0.12, 0.26),
              "rounded": (0.12, 0.26), "track": (0.1, 0.18), "rolled": (0.1, 0.24)}

TEMPLATE_PARAMS: dict[str, Any] = {
    "seats": 2, "seat_unit": 0.65, "depth": 0.9, "foot_height": 0.0, "base_top": 0.32,
    "cushion_thickness": 0.14, "cushions": 2, "back_top": 0.78, "back_thickness": 0.2,
    "back_cushions": False, "back_cushion_thickness": 0.0, "arm_style": "box",
    "arm_width": 0.18, "arm_top": 0.62,
    "body_color": [0.55, 0.5, 0.45, 1.0], "cushion_color": [0.6, 0.55, 0.5, 1.0],
    "foot_color": [0.2, 0.15, 0.1, 1.0],
}


def sample_params(rng: np.random.Generator, held_out: bool | None = None
                  ) -> dict[str, Any]:
    """Draw one sofa's parameters (plain Python values).

    ``held_out``: which arm styles, see ``StyleAxis.pick``.
    """
    u = rng.uniform
    layout = str(rng.choice(LAYOUTS, p=[0.5, 0.25, 0.25]))
    if layout == "loveseat":
        seats, seat_unit, depth = 2, u(0.5, 0.62), u(0.78, 0.92)
    else:  # a sectional's seats include the chaise's
        seats = int(rng.choice([3, 4], p=[0.75, 0.25]) if layout == "sofa" else
                    rng.choice([2, 3]))
        seat_unit, depth = u(0.55, 0.72), u(0.8, 1.02)
    arm_style = STYLE.pick(rng, held_out)
    base_top = u(0.22, 0.36)
    ct = u(0.08, 0.18)
    body_mat, body = materials.random_finish(rng, ("fabric", "leather"), (0.75, 0.25))
    cushion = body if rng.random() < 0.6 else materials.random_color(rng, body_mat)
    main_seats = seats - (layout == "sectional")  # the chaise has its own cushion
    return {
        "layout": layout, "seats": seats, "seat_unit": seat_unit, "depth": depth,
        "foot_height": 0.0 if rng.random() < 0.35 else u(0.04, 0.15), "base_top": base_top,
        "cushion_thickness": ct, "cushions": int(rng.integers(1, main_seats + 1)),
        "back_top": base_top + ct + u(0.25, 0.55), "back_thickness": u(0.12, 0.28),
        "back_cushions": bool(rng.random() < 0.5), "back_cushion_thickness": u(0.08, 0.16),
        "arm_style": arm_style, "arm_width": u(*_ARM_WIDTH[arm_style]),
        "arm_top": base_top + ct + u(0.08, 0.3),
        "body_color": body.tolist(), "cushion_color": cushion.tolist(),
        "foot_color": materials.random_color(rng, str(rng.choice(["wood", "metal"]))).tolist(),
        # Block feet at the corners, or tapered round legs (mid-century sofas).
        "foot_style": str(rng.choice(["block", "legs"], p=[0.6, 0.4])),
        "leg_radius": u(0.015, 0.03),
        "chaise_side": int(rng.choice([1, -1])), "chaise_length": u(0.45, 0.7),
    }


def _span(a: float, b: float) -> tuple[float, float]:
    return min(a, b), max(a, b)


def _arm(p: dict[str, Any], s: int, x_back: float, x_front: float, y0: float, top: float,
         z_in: float, z_out: float, seat_pts: np.ndarray) -> tuple[list, np.ndarray,
                                                                 np.ndarray]:
    """Side ``s``'s arm from ``y0`` to ``top`` between |z| ``z_in`` and ``z_out``.

    Returns its parts, the arm keypoints (2, 3) (back-top, front-top on the outer edge)
    and ``seat_pts`` (2, 3) (seat back, front on the arm's inner face) moved onto the
    arm's rounding where it has one.
    """
    style, aw, body = p["arm_style"], p["arm_width"], p["body_color"]
    z0, z1 = _span(s * z_out, s * z_in)
    lo, hi = np.array([x_back, y0, z0]), np.array([x_front, top, z1])
    corners = np.array([[x_back, top, s * z_out], [x_front, top, s * z_out]])
    if style in ("box", "thin"):
        return [parts.box(lo, hi, body, np.random.default_rng(1))], corners, seat_pts
    if style in ("rounded", "track"):  # track: square, only the edges softened
        r = min(0.45 * aw, 0.08) if style == "rounded" else min(0.2 * aw, 0.02)
        return ([parts.rounded_box(lo, hi, r, body)], parts.rounded_point(lo, hi, r, corners),
                parts.rounded_point(lo, hi, r, seat_pts))
    # Rolled: a block under a roll; the keypoints are the top of the roll, back and front.
    r = 0.5 * aw + 0.02
    zc = s * (z_in + aw / 2)
    hi[1] = top - r
    out = [parts.box(lo, hi, body, np.random.default_rng(1)),
           parts.cylinder([x_back + 0.01, top - r, zc], [x_front, top - r, zc], r, body,
                          sections=32)]
    return out, np.array([[x_back + 0.01, top, zc], [x_front, top, zc]]), seat_pts


def _feet(p: dict[str, Any], corners: list[tuple[float, float, int, int]]) -> list:
    """Block feet or round legs under ``corners`` (x, z, sx, sz): the foot reaches out to
    (x, z) and in toward -sx, -sz."""
    fh, out = p["foot_height"], []
    if p.get("foot_style") == "legs":
        r = p["leg_radius"]
        for x, z, sx, sz in corners:
            foot = np.array([x - sx * r, 0.0, z - sz * r])
            out.append(parts.leg(foot, foot + [0, fh + 0.01, 0], 0.6 * r, r, p["foot_color"],
                                 rng=np.random.default_rng(2)))
        return out
    fs = min(0.08, 0.2 * p["depth"])
    for x, z, sx, sz in corners:
        (xa, xb), (za, zb) = _span(x, x - sx * fs), _span(z, z - sz * fs)
        out.append(parts.box([xa, 0.0, za], [xb, fh + 0.005, zb], p["foot_color"],
                             np.random.default_rng(2)))
    return out


def build(p: dict[str, Any]) -> ShapeInstance:
    """Build the sofa described by ``p`` (from ``sample_params``; older parameter sets
    without a layout build a plain sofa)."""
    aw, style = p["arm_width"], p["arm_style"]
    length = p["seats"] * p["seat_unit"] + 2 * aw
    xf, xb, zo = p["depth"] / 2, -p["depth"] / 2, length / 2
    zi = zo - aw
    sectional = p.get("layout", "sofa") == "sectional"
    side = p["chaise_side"] if sectional else 0
    # Front edge x of each side (the chaise side's runs to the chaise front); the chaise
    # covers |z| in [zc, zo] on its side.
    x_front = {s: xf + (p["chaise_length"] if s == side else 0.0) for s in (1, -1)}
    zc = zi - p["seat_unit"]
    fh, bt_ = p["foot_height"], p["back_thickness"]
    seat_top = p["base_top"] + p["cushion_thickness"]
    arm_top = max(p["arm_top"], seat_top + 0.05)
    if style == "rolled":
        # The roll sits above the seat so the seat keypoints stay on the arm's inner face.
        arm_top = max(arm_top, seat_top + 0.5 * aw + 0.05)
    back_top = max(p["back_top"], arm_top + 0.08)
    body, cush = p["body_color"], p["cushion_color"]
    out = []
    # Base and back span the whole length; arms overlap them so everything is one body.
    out.append(parts.box([xb, fh, -zo], [xf, p["base_top"], zo], body, np.random.default_rng(0)))
    if sectional:
        out.append(parts.box([xf - 0.01, fh, _span(side * zc, side * zo)[0]],
                             [x_front[side], p["base_top"], _span(side * zc, side * zo)[1]],
                             body, np.random.default_rng(0)))
    back_lo, back_hi = np.array([xb, fh, -zo]), np.array([xb + bt_, back_top, zo])
    back_r = min(0.35 * bt_, 0.06)
    out.append(parts.rounded_box(back_lo, back_hi, back_r, body))
    x_seat_back = xb + bt_
    if p["back_cushions"]:
        bct = p["back_cushion_thickness"]
        edges = np.linspace(-zi, zi, p["seats"] + 1)
        for z0, z1 in zip(edges[:-1], edges[1:]):
            out.append(parts.rounded_box([xb + bt_ - 0.02, seat_top - 0.01, z0 + 0.005],
                                         [xb + bt_ + bct, back_top - 0.06, z1 - 0.005],
                                         0.4 * bct, cush))
        x_seat_back += bct
    # Seat cushions: the main run's split evenly, the chaise's one long cushion; the
    # outermost cushion of each side carries an armless sofa's seat keypoints.
    z_lo, z_hi = (-zi, zi) if not sectional else _span(-side * zi, side * zc)
    edges = np.linspace(z_lo, z_hi, p["cushions"] + 1)
    seat_r = 0.3 * p["cushion_thickness"]
    x_cush, y_cush = xb + bt_ - 0.01, p["base_top"] - 0.01
    outer = {}
    for z0, z1 in zip(edges[:-1], edges[1:]):
        lo, hi = [x_cush, y_cush, z0 + 0.003], [xf, seat_top, z1 - 0.003]
        out.append(parts.rounded_box(lo, hi, seat_r, cush))
        outer.setdefault(-1, (lo, hi))
        outer[1] = (lo, hi)
    if sectional:
        z0, z1 = _span(side * zc, side * zi)
        outer[side] = [x_cush, y_cush, z0 + 0.003], [x_front[side], seat_top, z1 - 0.003]
        out.append(parts.rounded_box(*outer[side], seat_r, cush))
    arms, side_pts = [], {}
    for s in (1, -1):
        seat_pts = np.array([[x_seat_back, seat_top, s * zi], [x_front[s], seat_top, s * zi]])
        if style == "none":
            seat_pts = parts.rounded_point(*outer[s], seat_r, seat_pts)
            arm_pts = np.array([[xb, p["base_top"], s * zo], [x_front[s], p["base_top"], s * zo]])
        else:
            new, arm_pts, seat_pts = _arm(p, s, xb, x_front[s], fh, arm_top, zi, zo, seat_pts)
            arms += new
        side_pts[s] = seat_pts, arm_pts
    out += arms
    legs = fh > 0 and p.get("foot_style") == "legs"
    if fh > 0:
        corners = [(x_front[sz] if sx > 0 else xb, sz * zo, sx, sz)
                   for sx in (1, -1) for sz in (1, -1)]
        if sectional:  # the chaise's inner front corner, the main front's beside it
            corners += [(x_front[side], side * zc, 1, -side), (xf, side * zc, 1, side)]
        out += _feet(p, corners)
    # Floor keypoints: the outer bottom corners of the block feet or base, or the bottom
    # centres of the round legs.
    inset = p["leg_radius"] if legs else 0.0
    top_corner = parts.rounded_point(back_lo, back_hi, back_r, [xb + bt_, back_top, zo])
    kp = {}
    for s in (1, -1):
        seat_pts, arm_pts = side_pts[s]
        kp[s] = np.stack([[xb + inset, 0.0, s * (zo - inset)],
                          [x_front[s] - inset, 0.0, s * (zo - inset)],
                          seat_pts[0], seat_pts[1], arm_pts[0], arm_pts[1],
                          top_corner * [1.0, 1.0, s]])
    if not sectional:  # exactly symmetric
        kp[-1] = kp[1] * [1.0, 1.0, -1.0]
    return finalize("sofa", out, np.concatenate([kp[1], kp[-1]]), p)
