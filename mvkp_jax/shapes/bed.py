"""Procedural beds: a frame on block legs (or a platform to the floor), a rounded
mattress with optional pillows, headboards (panel, arched, upholstered, slatted with
posts; slatted is the held-out style), optional footboards or foot posts, and four-poster
beds (tall corner posts whose tops are the bedpost keypoints, maybe a canopy frame).

Working units are metres; floor at y = 0, the headboard at the back (-x), width along z.
Keypoints (docs/method.md section 4, left = +z): 0 frame_back1 (back-left, floor), 1
frame_front1 (front-left, floor), 2 mattress back-left top, 3 mattress front-left top, 4
headboard top-left corner, then 5-9 the same on the right (-z).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mvkp_jax.shapes import materials, parts, styles
from mvkp_jax.shapes.instance import ShapeInstance, finalize

# Slatted headboards only in the out-of-family test split.
STYLE = styles.StyleAxis("head_style", ("panel", "arched", "upholstered", "slats"),
                         (0.3, 0.2, 0.3, 0.2), ("slats",))
FOOT_STYLES = ("none", "panel", "posts")

TEMPLATE_PARAMS: dict[str, Any] = {
    "length": 2.0, "width": 2.05, "frame_bottom": 0.05, "frame_height": 0.12,
    "mattress_thickness": 0.15, "mattress_inset": 0.02, "head_style": "panel",
    "head_height": 0.65, "head_thickness": 0.06, "arch": 0.0, "slats": 0,
    "foot_style": "none", "foot_height": 0.0, "pillows": 0,
    "frame_color": [0.45, 0.3, 0.18, 1.0], "mattress_color": [0.9, 0.9, 0.88, 1.0],
    "head_color": [0.45, 0.3, 0.18, 1.0], "pillow_color": [0.95, 0.95, 0.95, 1.0],
}


def sample_params(rng: np.random.Generator, held_out: bool | None = None
                  ) -> dict[str, Any]:
    """Draw one bed's parameters (plain Python values).

    ``held_out``: which styles, see ``StyleAxis.pick``.
    """
    u = rng.uniform
    head_style = STYLE.pick(rng, held_out)
    frame_mat, frame = materials.random_finish(rng, ("wood", "paint", "fabric"), (0.6, 0.2, 0.2))
    head = (materials.random_color(rng, str(rng.choice(["fabric", "leather"])))
            if head_style == "upholstered" else frame)
    return {
        "length": u(1.9, 2.25), "width": u(0.95, 2.0),
        "frame_bottom": 0.0 if rng.random() < 0.25 else u(0.05, 0.3),
        "frame_height": u(0.1, 0.28), "mattress_thickness": u(0.14, 0.3),
        "mattress_inset": u(0.0, 0.04), "head_style": head_style,
        "head_height": u(0.25, 0.9),
        "head_thickness": u(0.08, 0.16) if head_style == "upholstered" else u(0.03, 0.08),
        "arch": u(0.05, 0.25) if head_style == "arched" else 0.0,
        "slats": int(rng.integers(3, 10)) if head_style == "slats" else 0,
        "foot_style": str(rng.choice(FOOT_STYLES, p=[0.5, 0.35, 0.15])),
        "foot_height": u(0.0, 0.25), "pillows": int(rng.choice([0, 1, 2], p=[0.3, 0.3, 0.4])),
        "frame_material": frame_mat, "frame_color": frame.tolist(),
        "mattress_color": materials.random_color(rng, "fabric").tolist(),
        "head_color": head.tolist(), "pillow_color": materials.random_color(rng, "fabric").tolist(),
        # Four-poster: tall corner posts (the bedpost tops are their tops), maybe a canopy.
        "four_poster": bool(rng.random() < 0.15), "post_height": u(1.6, 2.2),
        "canopy": bool(rng.random() < 0.6),
    }


def _headboard(p: dict[str, Any], xb: float, top: float, zo: float) -> tuple[list, np.ndarray]:
    """Headboard parts from the floor and its outer rear corners (4, 3): top-left,
    top-right, bottom-left, bottom-right."""
    ht, col = p["head_thickness"], p["head_color"]
    rng = np.random.default_rng(0)
    corners = np.array([[xb, top, zo], [xb, top, -zo], [xb, 0.0, zo], [xb, 0.0, -zo]])
    style = p["head_style"]
    if style == "panel":
        return [parts.box([xb, 0.0, -zo], [xb + ht, top, zo], col, rng)], corners
    if style == "arched":
        return [parts.prism_x(parts.arch_polygon(zo, 0.0, top, top + p["arch"]), xb, xb + ht,
                              col, rng)], corners
    if style == "upholstered":
        # A flat plinth to the floor under a padded panel.
        y_pad = p["frame_bottom"] + p["frame_height"]
        plinth = parts.box([xb, 0.0, -zo], [xb + ht, y_pad + 0.02, zo], col, rng)
        lo, hi = np.array([xb, y_pad, -zo]), np.array([xb + ht, top, zo])
        r = 0.4 * ht
        corners[:2] = parts.rounded_point(lo, hi, r, corners[:2])
        return [plinth, parts.rounded_box(lo, hi, r, col)], corners
    post = 0.07
    out = [parts.box([xb, 0.0, zo - post], [xb + post, top, zo], col, rng),
           parts.box([xb, 0.0, -zo], [xb + post, top, -zo + post], col, rng)]
    rail_lo = p["frame_bottom"] + p["frame_height"] + p["mattress_thickness"] - 0.05
    out.append(parts.box([xb + 0.01, top - 0.08, -zo + post - 0.005],
                         [xb + post - 0.01, top - 0.01, zo - post + 0.005], col, rng))
    out.append(parts.box([xb + 0.01, rail_lo - 0.06, -zo + post - 0.005],
                         [xb + post - 0.01, rail_lo, zo - post + 0.005], col, rng))
    n = p["slats"]
    inner = 2 * (zo - post)
    sw = min(0.06, inner / (2 * n + 1))
    for z in np.linspace(-inner / 2 + 1.5 * sw, inner / 2 - 1.5 * sw, n):
        out.append(parts.box([xb + 0.02, rail_lo - 0.01, z - sw / 2],
                             [xb + post - 0.02, top - 0.07, z + sw / 2], col, rng))
    return out, corners


def build(p: dict[str, Any]) -> ShapeInstance:
    """Build the bed described by ``p`` (from ``sample_params``)."""
    xb, xf, zo = -p["length"] / 2, p["length"] / 2, p["width"] / 2
    fb, fh, ht = p["frame_bottom"], p["frame_height"], p["head_thickness"]
    frame_top = fb + fh
    m_top = frame_top + p["mattress_thickness"]
    head_top = m_top + p["head_height"]
    rng = np.random.default_rng(1)
    out = [parts.box([xb + ht - 0.01, fb, -zo], [xf, frame_top, zo], p["frame_color"], rng)]
    if fb > 0:
        leg = 0.08
        for x0, sx in ((xf, 1), (xb + ht, -1)):
            for sz in (1, -1):
                z0 = sz * zo
                lo = [min(x0, x0 - sx * leg), 0.0, min(z0, z0 - sz * leg)]
                hi = [max(x0, x0 - sx * leg), fb + 0.005, max(z0, z0 - sz * leg)]
                out.append(parts.box(lo, hi, p["frame_color"], rng))
    mi = p["mattress_inset"]
    m_lo = np.array([xb + ht - 0.005, frame_top - 0.005, -zo + mi])
    m_hi = np.array([xf - mi, m_top, zo - mi])
    m_r = 0.3 * p["mattress_thickness"]
    out.append(parts.rounded_box(m_lo, m_hi, m_r, p["mattress_color"]))
    mattress_pts = parts.rounded_point(m_lo, m_hi, m_r, [[m_lo[0], m_top, m_hi[2]],
                                                         [m_hi[0], m_top, m_hi[2]]])
    if p["pillows"]:
        edges = np.linspace(-zo + mi + 0.05, zo - mi - 0.05, p["pillows"] + 1)
        for z0, z1 in zip(edges[:-1], edges[1:]):
            out.append(parts.rounded_box([xb + ht + 0.03, m_top - 0.02, z0 + 0.02],
                                         [xb + ht + 0.45, m_top + 0.12, z1 - 0.02], 0.05,
                                         p["pillow_color"]))
    head, head_pts = _headboard(p, xb, head_top, zo)
    out += head
    foot_style = p["foot_style"]
    poster = bool(p.get("four_poster")) and p["post_height"] > head_top + 0.1
    if poster:
        foot_style, ph, post = "posts", p["post_height"], 0.08
        for sz in (1, -1):
            z0, z1 = sorted((sz * zo, sz * (zo - post)))
            out.append(parts.box([xb, 0.0, z0], [xb + post, ph, z1], p["frame_color"], rng))
        head_pts = head_pts.copy()
        head_pts[0] = [xb, ph, zo]  # the post's outer rear top corner
    if foot_style != "none":
        ftop = (frame_top + p["foot_height"] if foot_style == "panel" else
                p["post_height"] if poster else m_top + 0.1)
        tf = 0.05
        if foot_style == "panel":
            out.append(parts.box([xf - 0.002, 0.0, -zo], [xf + tf, ftop, zo], p["frame_color"],
                                 rng))
        else:
            for sz in (1, -1):
                z0 = sz * zo
                out.append(parts.box([xf - 0.002, 0.0, min(z0, z0 - sz * 0.08)],
                                     [xf + tf, ftop, max(z0, z0 - sz * 0.08)],
                                     p["frame_color"], rng))
        x_front = xf + tf
        if poster and p["canopy"]:  # rails joining the post tops
            ph, c = p["post_height"], p["frame_color"]
            for sz in (1, -1):
                z0, z1 = sorted((sz * zo, sz * (zo - 0.06)))
                out.append(parts.box([xb, ph - 0.06, z0], [x_front, ph, z1], c, rng))
            for x0, x1 in ((xb, xb + 0.06), (x_front - 0.06, x_front)):
                out.append(parts.box([x0, ph - 0.06, -zo], [x1, ph, zo], c, rng))
    else:
        x_front = xf
    kp = []
    for s in (1, -1):
        m = np.array([1.0, 1.0, s])
        kp.append(np.stack([head_pts[2] * m, np.array([x_front, 0.0, zo]) * m,
                            mattress_pts[0] * m, mattress_pts[1] * m, head_pts[0] * m]))
    return finalize("bed", out, np.concatenate(kp), p)
