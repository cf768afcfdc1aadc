"""Procedural chairs in six styles, each with continuous parameters and discrete options:

- standard: four legs (round/square/tapered, splayed) or a 4-spoke pedestal, solid,
  arched, tapered, upholstered, slatted or railed backs, optional arms, cushion, stretchers;
- armchair: upholstered seat and back between two upholstered arm blocks on short legs;
- bentwood: thin round splayed legs with a stretcher frame and a bent (curved) top rail on
  thin round posts (thin-frame / bent-wood chairs);
- bench: a long seat on four legs, with or without a back;
- office (held out): a 5-star swivel base with casters, a gas-lift column, an upholstered
  seat and a separate back on a support bar, optional T-arms;
- stool (held out): a square or round seat on four splayed legs, low or bar height, with
  or without a low back.

Working units are metres before normalisation; floor at y = 0, seat front toward +x.
Keypoints (docs/method.md section 4): feet 0-3 (front-left, front-right, back-right,
back-left; left = +z), seat top corners 4-7 in the same order, back top corners 8 (left)
and 9 (right), mid-thickness on the back's top face. A round stool seat's corners are
its rim points at 45 degrees. The 5-star base's four feet are the casters of the four
spokes nearest the diagonals (the fifth spoke points straight ahead or behind). A chair
without a back (a stool or bench so drawn) has no back corners: keypoints 8 and 9 sit on
the seat's back corners and are ``absent`` (never visible).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mvkp_jax.shapes import materials, parts, styles
from mvkp_jax.shapes.instance import ShapeInstance, finalize

# Office chairs and stools only in the out-of-family test split; older parameter sets
# without a style are "standard".
STYLE = styles.StyleAxis("style", ("standard", "armchair", "bentwood", "bench", "office",
                                   "stool"), (0.44, 0.12, 0.12, 0.08, 0.13, 0.11),
                         ("office", "stool"), default="standard")
LEG_STYLES = ("round", "square", "tapered_round", "tapered_square", "pedestal")
BACK_STYLES = ("solid", "arched", "tapered", "upholstered", "slats_vertical",
               "slats_horizontal")
BACKLESS = (8, 9)

TEMPLATE_PARAMS: dict[str, Any] = {
    "style": "standard",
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


def _standard_params(rng: np.random.Generator) -> dict[str, Any]:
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


def _armchair(rng: np.random.Generator, p: dict[str, Any]) -> None:
    u = rng.uniform
    leg_style = str(rng.choice(["round", "square", "tapered_round", "tapered_square"]))
    cover = materials.random_color(rng, str(rng.choice(["fabric", "leather"]))).tolist()
    p.update({
        "seat_width": u(0.46, 0.62), "seat_depth": u(0.46, 0.6), "seat_height": u(0.38, 0.46),
        "seat_thickness": u(0.08, 0.15), "leg_style": leg_style, "leg_radius": u(0.015, 0.03),
        "leg_taper": u(0.5, 0.8) if leg_style.startswith("tapered") else 1.0,
        "leg_inset": 0.0, "splay_front": 0.0, "splay_back": 0.0, "splay_side": 0.0,
        "stretchers": False, "back_style": "upholstered", "back_height": u(0.3, 0.55),
        "back_thickness": u(0.08, 0.18), "recline": u(0.02, 0.12), "arch": 0.0,
        "back_taper": 1.0, "slats": 0, "arms": False, "cushion": False,
        "arm_width": u(0.07, 0.2), "arm_height": u(0.14, 0.26), "arm_drop": u(0.0, 0.12),
        "seat_color": cover, "back_color": cover,
        "arm_color": cover if rng.random() < 0.8 else p["frame_color"],
    })


def _bentwood(rng: np.random.Generator, p: dict[str, Any]) -> None:
    u = rng.uniform
    mat, frame = materials.random_finish(rng, ("wood", "metal", "paint"), (0.6, 0.25, 0.15))
    r = u(0.009, 0.015)
    p.update({
        "seat_width": u(0.38, 0.48), "seat_depth": u(0.38, 0.46), "seat_height": u(0.43, 0.48),
        "seat_thickness": u(0.015, 0.035), "leg_style": "round", "leg_radius": r,
        "leg_taper": 1.0, "leg_inset": u(0.0, 0.02), "splay_front": u(0.01, 0.05),
        "splay_back": u(0.03, 0.09), "splay_side": u(0.01, 0.05), "stretchers": True,
        "back_style": "bentwood", "back_height": u(0.3, 0.5), "back_thickness": 2 * r,
        "post_size": 2 * r, "recline": u(0.03, 0.12), "arch": 0.0, "back_taper": 1.0,
        "slats": int(rng.integers(1, 4)), "bend": u(0.02, 0.1), "arms": False,
        "cushion": bool(rng.random() < 0.3), "frame_material": mat,
        "frame_color": frame.tolist(), "back_color": frame.tolist(),
        "seat_color": (frame if rng.random() < 0.6 else
                       materials.random_color(rng, "wood")).tolist(),
    })


def _bench(rng: np.random.Generator, p: dict[str, Any]) -> None:
    u = rng.uniform
    back = str(rng.choice(["none", "solid", "upholstered", "slats_vertical",
                           "slats_horizontal"], p=[0.5, 0.12, 0.12, 0.14, 0.12]))
    p.update({
        "seat_width": u(0.9, 1.7), "seat_depth": u(0.3, 0.46), "seat_height": u(0.4, 0.48),
        "leg_style": str(rng.choice(LEG_STYLES[:4])), "arms": False, "cushion": False,
        "has_back": back != "none", "back_style": back if back != "none" else "solid",
        "back_height": u(0.25, 0.45),
        "back_thickness": u(0.05, 0.1) if back == "upholstered" else u(0.015, 0.04),
        "slats": int(rng.integers(3, 11)) if back.startswith("slats") else 0,
        "back_taper": 1.0, "arch": 0.0,
        "stretchers": bool(rng.random() < 0.5),
    })
    if back == "upholstered":
        p["back_color"] = p["seat_color"]


def _office(rng: np.random.Generator, p: dict[str, Any]) -> None:
    u = rng.uniform
    cover = materials.random_color(rng, str(rng.choice(["fabric", "leather"]))).tolist()
    base = materials.random_finish(rng, ("metal", "paint"), (0.5, 0.5))[1]
    p.update({
        "seat_width": u(0.44, 0.54), "seat_depth": u(0.42, 0.52), "seat_height": u(0.42, 0.54),
        "seat_thickness": u(0.07, 0.12), "leg_style": "star", "pedestal_reach": u(0.28, 0.34),
        "spoke_ahead": bool(rng.random() < 0.5), "column_radius": u(0.02, 0.035),
        "back_style": "office", "back_gap": u(0.03, 0.1), "back_height": u(0.35, 0.7),
        "back_thickness": u(0.04, 0.09), "back_width": u(0.8, 1.0), "recline": u(0.02, 0.1),
        "arms": bool(rng.random() < 0.6), "arm_height": u(0.18, 0.26), "cushion": False,
        "stretchers": False, "seat_color": cover,
        "back_color": cover if rng.random() < 0.7 else
        materials.random_color(rng, "fabric").tolist(),
        "frame_color": base.tolist(), "frame_material": "metal",
    })


def _stool(rng: np.random.Generator, p: dict[str, Any]) -> None:
    u = rng.uniform
    bar = rng.random() < 0.5
    back = str(rng.choice(["none", "solid", "upholstered", "slats_vertical"],
                          p=[0.65, 0.12, 0.1, 0.13]))
    splay = u(0.02, 0.07)
    p.update({
        "seat_shape": str(rng.choice(["square", "round"])), "seat_width": u(0.3, 0.42),
        "seat_height": u(0.6, 0.8) if bar else u(0.42, 0.52),
        "seat_thickness": u(0.025, 0.06), "leg_style": str(rng.choice(LEG_STYLES[:4])),
        "leg_radius": u(0.012, 0.025), "leg_inset": u(0.0, 0.03), "splay_front": splay,
        "splay_back": splay, "splay_side": splay, "stretchers": bool(rng.random() < 0.7),
        "has_back": back != "none", "back_style": back if back != "none" else "solid",
        "back_height": u(0.12, 0.28), "back_thickness": u(0.04, 0.08) if back == "upholstered"
        else u(0.015, 0.035), "slats": int(rng.integers(2, 5)) if back != "none" else 0,
        "back_taper": 1.0, "arch": 0.0, "recline": u(0.0, 0.06), "arms": False,
        "cushion": False,
    })
    p["seat_depth"] = p["seat_width"]


_STYLE_SAMPLERS = {"armchair": _armchair, "bentwood": _bentwood, "bench": _bench,
                   "office": _office, "stool": _stool}


def sample_params(rng: np.random.Generator, held_out: bool | None = None) -> dict[str, Any]:
    """Draw one chair's parameters (plain Python values, JSON-serialisable).

    Args:
      held_out: None: any style; False: in-family styles only; True: only the held-out
        ones (``StyleAxis.pick``).
    """
    style = STYLE.pick(rng, held_out)
    p = {"style": style, **_standard_params(rng)}
    if style in _STYLE_SAMPLERS:
        _STYLE_SAMPLERS[style](rng, p)
    return p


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
    if p["leg_style"] == "star":
        return _star_base(p, y_under)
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


def _star_base(p: dict[str, Any], y_under: float) -> tuple[list, np.ndarray]:
    """5-star swivel base: column, five spokes with casters; feet (4, 3) are the casters
    of the four spokes nearest the diagonals, in the schema order."""
    reach, hub_y, caster, col = p["pedestal_reach"], 0.1, 0.05, p["frame_color"]
    rng = np.random.default_rng(3)
    out = [parts.cylinder([0, hub_y - 0.025, 0], [0, y_under - 0.03, 0], 1.6 * p["column_radius"],
                          col, rng=rng),
           parts.cylinder([0, y_under - 0.1, 0], [0, y_under + 0.005, 0], p["column_radius"],
                          [0.15, 0.15, 0.15, 1]),
           parts.box([-0.09, y_under - 0.045, -0.08], [0.07, y_under + 0.004, 0.08],
                     [0.12, 0.12, 0.12, 1])]
    first = 0.0 if p["spoke_ahead"] else 36.0
    feet = {}
    for k in range(5):
        a = np.deg2rad(first + 72.0 * k)
        f = np.array([reach * np.cos(a), 0.0, reach * np.sin(a)])
        out.append(parts.cylinder(f, f + [0, caster, 0], 0.024, [0.08, 0.08, 0.08, 1]))
        out.append(parts.leg(f + [0, caster - 0.012, 0], [0, hub_y, 0], 0.016, 0.024, col,
                             square=True))
        if abs(f[0]) > 1e-6 * reach and abs(f[2]) > 1e-6 * reach:
            feet[(int(np.sign(f[0])), int(np.sign(f[2])))] = f
    order = [(1, 1), (1, -1), (-1, -1), (-1, 1)]  # front-left, front-right, back-right, back-left
    return out, np.array([feet[s] for s in order])


def _bentwood_back(p: dict[str, Any], y0: float) -> tuple[list, np.ndarray]:
    """Two thin round posts joined by ``slats`` rails bent backwards in plan view."""
    w, d, top, col = p["seat_width"], p["seat_depth"], p["seat_height"] + p["back_height"], \
        p["back_color"]
    r = p["post_size"] / 2
    x, zh = -d / 2 + r, w / 2 - r
    out = [parts.cylinder([x, y0, s * zh], [x, top, s * zh], r, col, sections=12)
           for s in (1, -1)]
    z = np.linspace(zh, -zh, 9)
    bend = x - p["bend"] * (1 - (z / zh) ** 2)
    rails = max(int(p["slats"]), 1)
    for j in range(rails):
        y = top - j * 0.6 * p["back_height"] / max(rails, 2)
        pts = np.stack([bend, np.full_like(z, y), z], -1)
        out += [parts.cylinder(a, b, r if j == 0 else 0.8 * r, col, sections=12)
                for a, b in zip(pts[:-1], pts[1:])]
    return out, np.array([[x, top, zh], [x, top, -zh]])


def _office_back(p: dict[str, Any], y_under: float) -> tuple[list, np.ndarray]:
    """Upholstered back above a gap, on a bar from under the seat; top corners (2, 3)."""
    d, bt, sh = p["seat_depth"], p["back_thickness"], p["seat_height"]
    bw = p["seat_width"] * p["back_width"]
    xb, lo_y, top = -d / 2, sh + p["back_gap"], sh + p["back_height"]
    lo, hi = np.array([xb, lo_y, -bw / 2]), np.array([xb + bt, top, bw / 2])
    rad = 0.45 * bt
    bar = [0.12, 0.12, 0.12, 1]
    out = [parts.rounded_box(lo, hi, rad, p["back_color"]),
           parts.box([xb - 0.018, y_under - 0.04, -0.03], [xb + 0.25 * bt, lo_y + 0.12, 0.03],
                     bar),
           parts.box([xb - 0.018, y_under - 0.04, -0.03], [-0.05, y_under - 0.012, 0.03], bar)]
    corners = np.array([[xb + bt / 2, top, bw / 2], [xb + bt / 2, top, -bw / 2]])
    return out, parts.rounded_point(lo, hi, rad, corners)


def _back(p: dict[str, Any], y0: float) -> tuple[list, np.ndarray]:
    """Backrest parts (before the recline shear) and its top corners (2, 3): left, right."""
    w, d, bh, bt = p["seat_width"], p["seat_depth"], p["back_height"], p["back_thickness"]
    xb, top, col = -d / 2, p["seat_height"] + p["back_height"], p["back_color"]
    rng = np.random.default_rng(1)
    style = p["back_style"]
    if style == "bentwood":
        return _bentwood_back(p, y0)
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


def _arm_blocks(p: dict[str, Any]) -> list:
    """An armchair's two upholstered arm blocks beside the seat (z beyond +-w/2)."""
    w, d, sh, aw = p["seat_width"], p["seat_depth"], p["seat_height"], p["arm_width"]
    lo_y = sh - p["seat_thickness"] - p["arm_drop"]
    out = []
    for s in (1, -1):
        z0, z1 = sorted((s * (w / 2 - 0.005), s * (w / 2 + aw)))
        out.append(parts.rounded_box([-d / 2, lo_y, z0], [d / 2, sh + p["arm_height"], z1],
                                     0.3 * aw, p["arm_color"]))
    return out


def _t_arms(p: dict[str, Any], y_under: float) -> list:
    """An office chair's T-arms: a post from under the seat and a pad, each side."""
    w, ah, col = p["seat_width"], p["seat_height"] + p["arm_height"], [0.12, 0.12, 0.12, 1]
    out = []
    for s in (1, -1):
        z0, z1 = sorted((0.0, s * (w / 2 + 0.025)))
        out.append(parts.box([-0.03, y_under - 0.04, z0], [0.03, y_under - 0.015, z1], col))
        zp0, zp1 = sorted((s * (w / 2), s * (w / 2 + 0.025)))
        out.append(parts.box([-0.025, y_under - 0.04, zp0], [0.025, ah, zp1], col))
        zq0, zq1 = sorted((s * (w / 2 - 0.015), s * (w / 2 + 0.05)))
        out.append(parts.rounded_box([-0.13, ah - 0.03, zq0], [0.1, ah, zq1], 0.012, col))
    return out


def build(p: dict[str, Any]) -> ShapeInstance:
    """Build the chair described by ``p`` (from ``sample_params``)."""
    style = STYLE.of(p)
    w, d, sh, st = p["seat_width"], p["seat_depth"], p["seat_height"], p["seat_thickness"]
    y_under = sh - st
    rng = np.random.default_rng(2)
    seat_lo, seat_hi = np.array([-d / 2, y_under, -w / 2]), np.array([d / 2, sh, w / 2])
    seat_corners = np.array([[d / 2, sh, w / 2], [d / 2, sh, -w / 2],
                             [-d / 2, sh, -w / 2], [-d / 2, sh, w / 2]])
    frame_p = p  # the footprint the legs and back fit to
    if p.get("seat_shape") == "round":
        radius, c = w / 2, np.sqrt(0.5)
        seat = parts.elliptic_slab([0, 0, 0], radius, radius, y_under, sh, p["seat_color"],
                                   rng=rng)
        seat_corners[:, [0, 2]] *= c  # rim points at 45 degrees
        frame_p = {**p, "seat_width": w * c, "seat_depth": d * c}
    elif st > 0.055:  # upholstered seat: soft edges, keypoints on the rounded corners
        rad = 0.35 * st
        seat = parts.rounded_box(seat_lo, seat_hi, rad, p["seat_color"])
        seat_corners = parts.rounded_point(seat_lo, seat_hi, rad, seat_corners)
    else:
        seat = parts.box(seat_lo, seat_hi, p["seat_color"], rng)
    extra, upright = [], []
    if style == "armchair":
        upright = _arm_blocks(p)
        leg_top = y_under - p["arm_drop"] + 0.3 * p["arm_width"]
        legs, feet = _legs({**p, "seat_width": w + 2 * p["arm_width"]}, leg_top)
    else:
        legs, feet = _legs(frame_p, y_under)
    has_back = p.get("has_back", True)
    absent: tuple[int, ...] = ()
    if not has_back:
        back, back_top, absent = [], seat_corners[[3, 2]].copy(), BACKLESS
    elif style == "office":
        back, back_top = _office_back(p, y_under)
    else:
        back, back_top = _back(frame_p, y_under)
    if style == "office" and p["arms"]:
        upright += _t_arms(p, y_under)
    elif p["arms"]:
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
    if has_back:
        back_top[:, 0] -= p["recline"]
    keypoints = np.concatenate([feet, seat_corners, back_top])
    return finalize("chair", [seat, *legs, *back, *extra, *upright], keypoints, p, absent)
