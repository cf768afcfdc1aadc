"""Procedural CAD families per class (the embedded default data) and the fixed templates.

Each family samples parameters, builds a coloured ``trimesh`` in the ShapeNet frame and
returns the sparse keypoints that follow exactly from the parameters (schema order of
METHOD.md section 4). ``template_instance(category)`` is the one fixed template model of
the method for that class.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any, Callable

import numpy as np

from mvkp_jax.shapes import bed, chair, sofa, table
from mvkp_jax.shapes.instance import ShapeInstance


@dataclasses.dataclass(frozen=True)
class Family:
    """A parametric family: ``build(sample_params(rng))`` gives a random instance."""

    name: str
    sample_params: Callable[[np.random.Generator], dict[str, Any]]
    build: Callable[[dict[str, Any]], ShapeInstance]
    template_params: dict[str, Any]

    def sample(self, rng: np.random.Generator) -> ShapeInstance:
        """One random instance."""
        return self.build(self.sample_params(rng))


FAMILIES: dict[str, Family] = {
    m.__name__.rsplit(".", 1)[-1]: Family(m.__name__.rsplit(".", 1)[-1], m.sample_params,
                                          m.build, m.TEMPLATE_PARAMS)
    for m in (chair, sofa, table, bed)
}


def get_family(category: str) -> Family:
    """The family of ``category``; ValueError listing the valid names otherwise."""
    if category not in FAMILIES:
        raise ValueError(f"unknown category {category!r}; expected one of {sorted(FAMILIES)}")
    return FAMILIES[category]


def template_instance(category: str) -> ShapeInstance:
    """The fixed, deterministic template model of ``category``."""
    family = get_family(category)
    return family.build(copy.deepcopy(family.template_params))


__all__ = ["FAMILIES", "Family", "ShapeInstance", "get_family", "template_instance"]
