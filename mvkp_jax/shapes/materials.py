"""Random furniture colours: wood, fabric, leather, metal and painted finishes (RGBA)."""

from __future__ import annotations

import colorsys

import numpy as np

MATERIALS = ("wood", "fabric", "leather", "metal", "paint")


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array([*colorsys.hsv_to_rgb(h % 1.0, s, v), 1.0])


def random_color(rng: np.random.Generator, material: str) -> np.ndarray:
    """One RGBA colour (4,) in [0, 1] typical of ``material`` (one of ``MATERIALS``)."""
    if material == "wood":
        # Light birch/oak to dark walnut: orange-brown hues, medium saturation.
        return _hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.75), rng.uniform(0.22, 0.85))
    if material == "fabric":
        if rng.random() < 0.5:  # neutrals: greys, beiges, off-whites
            return _hsv(rng.uniform(0.0, 0.15), rng.uniform(0.0, 0.25), rng.uniform(0.25, 0.9))
        return _hsv(rng.random(), rng.uniform(0.25, 0.8), rng.uniform(0.2, 0.8))
    if material == "leather":
        return _hsv(rng.uniform(0.0, 0.1), rng.uniform(0.3, 0.8), rng.uniform(0.08, 0.55))
    if material == "metal":
        g = rng.uniform(0.35, 0.85)
        return np.array([g, g, g * rng.uniform(0.97, 1.05), 1.0]).clip(0, 1)
    if material == "paint":
        if rng.random() < 0.5:
            g = rng.choice([rng.uniform(0.05, 0.15), rng.uniform(0.85, 0.97)])
            return np.array([g, g, g, 1.0])
        return _hsv(rng.random(), rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9))
    raise ValueError(f"unknown material {material!r}; expected one of {MATERIALS}")


def random_finish(rng: np.random.Generator, choices: tuple[str, ...],
                  weights: tuple[float, ...] | None = None) -> tuple[str, np.ndarray]:
    """Pick a material from ``choices`` (optionally weighted) and a colour for it."""
    p = None if weights is None else np.asarray(weights, float) / np.sum(weights)
    material = str(rng.choice(choices, p=p))
    return material, random_color(rng, material)
