"""Procedural CAD families per class (the embedded default data) and the fixed templates.

Each family samples parameters, builds a coloured ``trimesh`` in the ShapeNet frame and
returns the sparse keypoints that follow exactly from the parameters (schema order of
docs/method.md section 4). ``template_instance(category)`` is the one fixed template model of
the method for that class.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from typing import Any, Callable

import numpy as np

from mvkp_jax.shapes import bed, chair, sofa, table
from mvkp_jax.shapes.instance import ShapeInstance


@dataclasses.dataclass(frozen=True)
class Family:
    """A parametric family: ``build(sample_params(rng))`` gives a random instance.

    ``style_of(params)`` names an instance's discrete style; the ``held_out_styles``
    appear only in the out-of-family test split (``sample(rng, held_out=True)``).
    """

    name: str
    sample_params: Callable[..., dict[str, Any]]
    build: Callable[[dict[str, Any]], ShapeInstance]
    template_params: dict[str, Any]
    style_of: Callable[[dict[str, Any]], str]
    styles: tuple[str, ...]
    held_out_styles: tuple[str, ...]
    # Bumped whenever a seed builds another instance than before, so that a data set made by
    # the old generator is never reused or resumed as this one's (``data.synthetic``).
    version: int = 1

    def sample(self, rng: np.random.Generator, held_out: bool | None = None
               ) -> ShapeInstance:
        """One random instance (``held_out``: see ``styles.pick``)."""
        return self.build(self.sample_params(rng, held_out))

    def is_held_out(self, params: dict[str, Any]) -> bool:
        """Whether ``params`` is of a held-out (out-of-family) style."""
        return self.style_of(params) in self.held_out_styles


FAMILIES: dict[str, Family] = {
    m.__name__.rsplit(".", 1)[-1]: Family(m.__name__.rsplit(".", 1)[-1], m.sample_params,
                                          m.build, m.TEMPLATE_PARAMS, m.STYLE.of,
                                          m.STYLE.names, m.STYLE.held_out,
                                          getattr(m, "GENERATOR_VERSION", 1))
    for m in (chair, sofa, table, bed)
}


BUILT_IN = tuple(FAMILIES)


def _user_family(category: str) -> Family | None:
    """A user category's family (``mvkp_jax.user_category.registry``), or None."""
    from mvkp_jax.user_category import registry  # lazy: it builds on this module

    return registry.family(category)


if os.environ.get("MVKP_CATEGORY_PATH"):  # user categories join the list (make_data's flag)
    from mvkp_jax.user_category import registry as _registry

    FAMILIES.update(_registry.families())


def get_family(category: str) -> Family:
    """The family of ``category``, built in or registered (``mvkp_jax.user_category``);
    ValueError listing the valid names otherwise."""
    found = FAMILIES.get(category) if category in BUILT_IN else _user_family(category)
    if found is None:
        raise ValueError(f"unknown category {category!r}; expected one of {sorted(FAMILIES)}")
    return found


def template_instance(category: str) -> ShapeInstance:
    """The fixed, deterministic template model of ``category``."""
    family = get_family(category)
    return family.build(copy.deepcopy(family.template_params))


__all__ = ["FAMILIES", "Family", "ShapeInstance", "get_family", "template_instance"]
