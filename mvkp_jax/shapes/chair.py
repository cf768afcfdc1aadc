"""Procedural chairs: four-legged (round/square/tapered, splayed) or pedestal chairs with
solid, arched, tapered, upholstered, slatted or railed backs, optional arms, cushion and
stretchers.

Working units are metres before normalisation; floor at y = 0, seat front toward +x.
Keypoints (METHOD.md section 4): feet 0-3 (front-left, front-right, back-right,
back-left; left = +z), seat top corners 4-7 in the same order, back top corners 8 (left)
and 9 (right), mid-thickness on the back's top face.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mvkp_jax.shapes import materials, parts
from mvkp_jax.shapes.instance import ShapeInstance, finalize

LEG_STYLES = ("round", "square", "tapered_round", "tapered_square", "pedestal")
BACK_STYLES = ("solid", "arched", "tapered", "upholstered", "slats_vertical",
               "slats_horizontal")

TEMPLATE_PARAMS: dict[str, Any] = {
    "seat_width": 0.44, "seat_depth": 0.42, "seat_height": 0.45, "seat_thickness": 0.04,
    "leg_style": "square", "leg_radius": 0.02, "leg_taper": 1.0, "leg_inset": 0.0,
    "splay_front": 0.01, "splay_back": 0.07, "splay_side": 0.02, "stretchers": False,
    "back_height": 0.40, "back_style": "solid", "back_thickness": 0.03, "recline": 0.05,
    "arch": 0.0, "back_taper": 1.0, "slats": 0, "post_size": 0.03, "arms": False,
    "arm_height": 0.22,
    "cushion": False, "cushion_thickness": 0.0, "pedestal_reach": 0.0,
    "frame_color": [0.45, 0.3, 0.18, 1.0], "seat_color": [0.45, 0.3, 0.18, 1.0],
    "back_color": [0.45, 0.3, 0.18, 1.0], "cushion_color": [0.6, 0.6, 0.6, 1.0],
}


def sample_params(rng: np.random.Generator) -> dict[str, Any]:
    """Draw one chair's parameters (plain Python values, JSON-serialisable)."""
    u = rng.uniform
    leg_style = str(rng.choice(LEG_STYLES, p=[0.28, 0.25, 0.15, 0.17, 0.15]))
    back_style = str(rng.choice(BACK_STYLES, p=[0.2, 0.13, 0.12, 0.2, 0.22, 0.13]))
    splayed = leg_style != "pedestal" and rng.random() < 0.4
    frame_mat, frame = materials.random_finish(rng, ("wood", "metal", "paint"), (0.6, 0.2, 0.2))
    upholstered = back_style == "upholstered" or rng.random() < 0.35
    seat = (materials.random_color(rng, str(rng.choice(["fabric", "leather"])))
            if upholstered else frame)
    back = seat if back_style == "upholstered" or rng.random() < 0.5 else frame
    return {
        "seat_width": u(0.38, 0.58), "seat_depth": u(0.38, 0.54), "seat_height": u(0.40, 0.50),
        "seat_thickness": u(0.06, 0.11) if upholstered else u(0.02, 0.05),
        "leg_style": leg_style, "leg_radius": u(0.012, 0.03),
        "leg_taper": u(0.45, 0.8) if leg_style.startswith("tapered") else 1.0,
        "leg_inset": u(0.0, 0.04),
        "splay_front": u(0.01, 0.06) if splayed else 0.0,
        "splay_back": u(0.01, 0.08) if splayed else 0.0,
        "splay_side": u(0.0, 0.05) if splayed else 0.0,
        "stretchers": bool(leg_style != "pedestal" and rng.random() < 0.35),
        "back_height": u(0.26, 0.58), "back_style": back_style,
        "back_thickness": u(0.05, 0.10) if back_style == "upholstered" else u(0.015, 0.04),
        "recline": u(0.0, 0.12), "arch": u(0.03, 0.12) if back_style == "arched" else 0.0,
        "back_taper": u(0.6, 0.92) if back_style == "tapered" else 1.0,
        "slats": int(rng.integers(2, 7)) if back_style.startswith("slats") else 0,
        "post_size": u(0.02, 0.045), "arms": bool(rng.random() < 0.25),
        "arm_height": u(0.17, 0.27), "cushion": bool(not upholstered and rng.random() < 0.4),
        "cushion_thickness": u(0.03, 0.07), "pedestal_reach": u(0.26, 0.34),
        "frame_material": frame_mat,
        "frame_color": frame.tolist(), "seat_color": seat.tolist(), "back_color": back.tolist(),
        "cushion_color": materials.random_color(rng, "fabric").tolist(),
    }


def _shear(mesh, y0: float, height: float, recline: float) -> None:
    """Lean everything above the seat (y > y0) backwards by ``recline`` at ``height``."""
    lean = np.clip(mesh.vertices[:, 1] - y0, 0.0, None) / height * recline
    mesh.vertices[:, 0] -= lean


def _legs(p: dict[str, Any], y_under: float) -> tuple[list, np.ndarray]:
    """Legs (or pedestal) and the feet keypoints (4, 3)."""
    w, d, r = p["seat_width"], p["seat_depth"], p["leg_radius"]
    col = p["frame_color"]
    rng = np.random.default_rng(0)
    out = []
    signs = [(1, 1), (1, -1), (-1, -1), (-1, 1)]  # front-left, front-right, back-right, back-left
    if p["leg_style"] == "pedestal":
        reach, hub_y, caster = p["pedestal_reach"], 0.09, 0.045
        out.append(parts.cylinder([0, hub_y - 0.02, 0], [0, y_under + 0.005, 0], 0.03, col))
        feet = []
        for sx, sz in signs:
            f = np.array([sx * reach / np.sqrt(2), 0.0, sz * reach / np.sqrt(2)])
            out.append(parts.cylinder(f, f + [0, caster, 0], 0.022, [0.1, 0.1, 0.1, 1]))
            out.append(parts.leg(f + [0, caster - 0.01, 0], [0, hub_y, 0], 0.018, 0.025, col,
                                 square=True))
            feet.append(f)
        return out, np.array(feet)
    square = p["leg_style"] in ("square", "tapered_square")
    feet, tops = [], []
    for sx, sz in signs:
        top = np.array([sx * (d / 2 - p["leg_inset"] - r), y_under + 0.005,
                        sz * (w / 2 - p["leg_inset"] - r)])
        splay_x = p["splay_front"] if sx > 0 else p["splay_back"]
        foot = np.array([top[0] + sx * splay_x, 0.0, top[2] + sz * p["splay_side"]])
        out.append(parts.leg(foot, top, r * p["leg_taper"], r, col, square=square, rng=rng))
        feet.append(foot)
        tops.append(top)
    if p["stretchers"]:
        h = 0.12 / y_under
        at = [f + h * (t - f) for f, t in zip(feet, tops)]
        rr = 0.6 * r
        out += [parts.cylinder(at[0], at[3], rr, col), parts.cylinder(at[1], at[2], rr, col),
                parts.cylinder((at[0] + at[3]) / 2, (at[1] + at[2]) / 2, rr, col)]
    return out, np.array(feet)


def _back(p: dict[str, Any], y0: float) -> tuple[list, np.ndarray]:
    """Backrest parts (before the recline shear) and its top corners (2, 3): left, right."""
    w, d, bh, bt = p["seat_width"], p["seat_depth"], p["back_height"], p["back_thickness"]
    xb, top, col = -d / 2, p["seat_height"] + p["back_height"], p["back_color"]
    rng = np.random.default_rng(1)
    style = p["back_style"]
    # The top corners sit mid-thickness on the back's top face: visible from the front
    # and from behind alike.
    xm = xb + (p["post_size"] if style.startswith("slats") else bt) / 2
    corners = np.array([[xm, top, w / 2], [xm, top, -w / 2]])
    if style == "solid":
        return [parts.box([xb, y0, -w / 2], [xb + bt, top, w / 2], col, rng)], corners
    if style == "tapered":  # narrower at the top
        wt = w * p["back_taper"]
        poly = [[-w / 2, y0], [w / 2, y0], [wt / 2, top], [-wt / 2, top]]
        corners[:, 2] *= p["back_taper"]
        return [parts.prism_x(poly, xb, xb + bt, col, rng)], corners
    if style == "arched":
        poly = parts.arch_polygon(w / 2, y0, top, top + p["arch"])
        return [parts.prism_x(poly, xb, xb + bt, col, rng)], corners
    if style == "upholstered":
        lo, hi = np.array([xb, y0, -w / 2]), np.array([xb + bt, top, w / 2])
        rad = 0.45 * bt
        return ([parts.rounded_box(lo, hi, rad, col)],
                parts.rounded_point(lo, hi, rad, corners))
    ps, frame = p["post_size"], p["frame_color"]
    out = [parts.box([xb, y0, w / 2 - ps], [xb + ps, top, w / 2], frame, rng),
           parts.box([xb, y0, -w / 2], [xb + ps, top, -w / 2 + ps], frame, rng)]
    rail = min(0.06, 0.3 * bh)
    out.append(parts.box([xb, top - rail, -w / 2 + ps - 0.002], [xb + ps * 0.8, top,
                                                                    w / 2 - ps + 0.002], col, rng))
    n = p["slats"]
    if style == "slats_vertical":
        inner = w - 2 * ps
        sw = min(0.05, inner / (2 * n + 1))
        for z in np.linspace(-inner / 2 + sw, inner / 2 - sw, n):
            out.append(parts.box([xb + 0.003, y0 + 0.002, z - sw / 2],
                                 [xb + ps * 0.6, top - rail + 0.003, z + sw / 2], col, rng))
    else:
        span = top - rail - p["seat_height"]
        sh = min(0.05, span / (2 * n + 1))
        for y in np.linspace(p["seat_height"] + span / (n + 1), top - rail - sh, n - 1):
            out.append(parts.box([xb, y, -w / 2 + ps - 0.002], [xb + ps * 0.7, y + sh,
                                                                w / 2 - ps + 0.002], col, rng))
    return out, corners


def build(p: dict[str, Any]) -> ShapeInstance:
    """Build the chair described by ``p`` (from ``sample_params``)."""
    w, d, sh, st = p["seat_width"], p["seat_depth"], p["seat_height"], p["seat_thickness"]
    y_under = sh - st
    rng = np.random.default_rng(2)
    seat_lo, seat_hi = np.array([-d / 2, y_under, -w / 2]), np.array([d / 2, sh, w / 2])
    seat_corners = np.array([[d / 2, sh, w / 2], [d / 2, sh, -w / 2],
                             [-d / 2, sh, -w / 2], [-d / 2, sh, w / 2]])
    if st > 0.055:  # upholstered seat: soft edges, keypoints on the rounded corners
        rad = 0.35 * st
        seat = parts.rounded_box(seat_lo, seat_hi, rad, p["seat_color"])
        seat_corners = parts.rounded_point(seat_lo, seat_hi, rad, seat_corners)
    else:
        seat = parts.box(seat_lo, seat_hi, p["seat_color"], rng)
    legs, feet = _legs(p, y_under)
    back, back_top = _back(p, y_under)
    extra = []
    if p["arms"]:
        ah, col, ps = sh + p["arm_height"], p["frame_color"], p["post_size"]
        for s in (1, -1):
            z_out, z_in = s * w / 2, s * (w / 2 - ps)
            lo_z, hi_z = min(z_out, z_in), max(z_out, z_in)
            extra.append(parts.box([d / 2 - 0.06, sh - 0.005, lo_z], [d / 2 - 0.06 + ps, ah,
                                                                      hi_z], col, rng))
            extra.append(parts.box([-d / 2, ah - 0.025, lo_z - 0.01 * (s < 0)],
                                   [d / 2 - 0.03, ah, hi_z + 0.01 * (s > 0)], col, rng))
    bh = p["back_height"]
    for part in back + extra:
        _shear(part, sh, bh, p["recline"])
    if p["cushion"]:
        m, ct = 0.015, p["cushion_thickness"]
        extra.append(parts.rounded_box([-d / 2 + p["back_thickness"], sh - 0.003, -w / 2 + m],
                                       [d / 2 - m, sh + ct, w / 2 - m], 0.4 * ct,
                                       p["cushion_color"]))
    back_top = back_top.copy()
    back_top[:, 0] -= p["recline"]
    keypoints = np.concatenate([feet, seat_corners, back_top])
    return finalize("chair", [seat, *legs, *back, *extra], keypoints, p)
