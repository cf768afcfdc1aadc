"""How ``experiments.capacity_sweep`` names its variants and gives each the same wall time; no
flags, so importable anywhere.

A variant is ``name:key=value,key=value`` (config overrides, values parsed as Python literals
where they parse) plus an optional ``@time=k`` that gives it k times the base's wall time (a
budget curve of the base, e.g. ``base_x3:@time=3``).
"""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from mvkp_jax.errors import UserError
from mvkp_jax.train.writer import read_metrics

# The issue's capacity levers at the base's wall time (the CPU presets' encoder: width 0.25,
# d = 64, the conv STN on), and the base trained three times as long.
DEFAULT_VARIANTS = (
    "base",
    "width_0.5:model.encoder.width=0.5",
    "width_1.0:model.encoder.width=1.0",
    "dim_128:model.encoder.descriptor_dim=128",
    "no_stn:model.encoder.use_conv_stn=False",
    "base_x3:@time=3",
)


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


def steady_rate(workdir: Path, stage: str = "descriptor", skip: int = 1) -> float:
    """Median ``steps_per_s`` of a stage's logged windows in ``workdir``'s metrics, the first
    ``skip`` (compilation) left out. Raises UserError when too few windows were logged."""
    rates = [r["steps_per_s"] for r in read_metrics(workdir, stage) if "steps_per_s" in r]
    if len(rates) <= skip:
        raise UserError(f"{workdir}: {len(rates)} logged windows of stage {stage!r}; "
                        f"need more than {skip} to measure steps/s (probe longer)")
    return float(np.median(rates[skip:]))


def equal_time_steps(base_steps: int, base_rate: float, rate: float,
                     time_factor: float = 1.0) -> int:
    """Steps a variant training at ``rate`` steps/s runs in ``time_factor`` times the wall
    time of ``base_steps`` steps at ``base_rate``."""
    if not (base_rate > 0 and rate > 0 and math.isfinite(base_rate) and math.isfinite(rate)):
        raise ValueError(f"rates must be positive and finite; got {base_rate}, {rate}")
    return max(1, round(base_steps * time_factor * rate / base_rate))
