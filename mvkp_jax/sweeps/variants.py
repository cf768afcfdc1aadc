"""A sweep's variants on the command line: ``name:key=value,key=value`` (config overrides,
values parsed as Python literals where they parse) plus, for the equal-time sweep, an
optional ``@time=k`` that gives it k times the base's wall time (``sweeps.capacity``)."""

from __future__ import annotations

import ast
import dataclasses
from typing import Any

from mvkp_jax.errors import UserError


@dataclasses.dataclass(frozen=True)
class Variant:
    """One row of the sweep: its config overrides and its share of the base's wall time."""

    name: str
    overrides: dict[str, Any]
    time_factor: float = 1.0


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_variant(spec: str) -> Variant:
    """``"width_0.5:model.encoder.width=0.5"`` -> Variant (see the module docstring)."""
    name, _, rest = spec.partition(":")
    name = name.strip()
    if not name or not all(c.isalnum() or c in "._-" for c in name):
        raise UserError(f"variant {spec!r}: its name (before ':') must be non-empty letters, "
                        "digits, '.', '_' or '-'")
    overrides, factor = {}, 1.0
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise UserError(f"variant {spec!r}: {item!r} is not key=value")
        key = key.strip()
        if key == "@time":
            factor = _literal(value.strip())
            if not isinstance(factor, (int, float)) or not factor > 0:
                raise UserError(f"variant {spec!r}: @time must be a positive number, got "
                                f"{value!r}")
            continue
        overrides[key] = _literal(value.strip())
    return Variant(name, overrides, float(factor))


def parse_variants(specs: list[str]) -> list[Variant]:
    """Parsed variants; the first is the reference of the time budget and of the differences."""
    variants = [parse_variant(s) for s in specs]
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise UserError(f"variant names must be unique; got {names}")
    if not variants:
        raise UserError("give at least one variant")
    return variants
