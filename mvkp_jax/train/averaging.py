"""Means of training metrics over a logging window, accumulated on device (CLU-style Average).

``update`` dispatches one small jitted add per step and never waits for the device, so the
training loop keeps running ahead of it; ``compute`` is the window's only device-to-host
transfer. The first step whose watched metric is not finite is tracked on device as well, so
the loop can stop with the exact step without a per-step sync.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def _scalar_items(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The 0-d numeric entries (the ones a log line can hold); reads shapes, not values."""
    return {k: v for k, v in metrics.items()
            if isinstance(v, (int, float, np.number, np.ndarray, jax.Array)) and np.ndim(v) == 0
            and (jnp.issubdtype(jnp.result_type(v), jnp.number)
                 or jnp.result_type(v) == jnp.bool_)}


def _make_fns(watch: str):
    def start(values):
        values = jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), values)
        ok = jnp.isfinite(values[watch])
        return {"totals": values, "count": jnp.int32(1),
                "first_bad": jnp.where(ok, 0, 1).astype(jnp.int32),
                "bad_value": jnp.where(ok, 0.0, values[watch])}

    def add(acc, values):
        values = jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), values)
        count = acc["count"] + 1
        new_bad = (acc["first_bad"] == 0) & ~jnp.isfinite(values[watch])
        return {"totals": jax.tree.map(jnp.add, acc["totals"], values), "count": count,
                "first_bad": jnp.where(new_bad, count, acc["first_bad"]),
                "bad_value": jnp.where(new_bad, values[watch], acc["bad_value"])}

    return jax.jit(start), jax.jit(add)


_FNS: dict[str, tuple] = {}


@dataclasses.dataclass
class Window:
    """What one transfer brings back: the means and the first non-finite step, if any."""

    means: dict[str, float]
    count: int
    non_finite: tuple[int, float] | None  # (1-based index in the window, value) of the first


class WindowMean:
    """Running means of a step's scalar metrics since the last ``reset``.

    Entries that are not 0-d numbers (curves, per-example arrays) are left out, like a log
    line would. ``watch`` names the metric whose first non-finite value is recorded.
    """

    def __init__(self, watch: str = "loss"):
        if watch not in _FNS:
            _FNS[watch] = _make_fns(watch)
        self.watch = watch
        self._start, self._add = _FNS[watch]
        self._acc: dict | None = None
        self.count = 0  # host-side mirror of the device count: no transfer needed

    def update(self, metrics: Mapping[str, Any]) -> None:
        if self.watch not in metrics:
            raise KeyError(f"metrics have no {self.watch!r} entry (got {sorted(metrics)})")
        values = _scalar_items(metrics)
        self._acc = self._start(values) if self._acc is None else self._add(self._acc, values)
        self.count += 1

    def compute(self) -> Window:
        """Transfers the window's sums (one ``device_get``) and divides by the count."""
        if self._acc is None:
            return Window({}, 0, None)
        acc = jax.device_get(self._acc)
        count = int(acc["count"])
        bad = int(acc["first_bad"])
        return Window({k: float(v) / count for k, v in acc["totals"].items()}, count,
                      (bad, float(acc["bad_value"])) if bad else None)

    def first_non_finite(self) -> tuple[int, float] | None:
        """(1-based index in the window, value) of the first non-finite step, or None.

        Transfers two numbers only (for checkpoint steps that are not logging steps).
        """
        if self._acc is None:
            return None
        bad, value = jax.device_get((self._acc["first_bad"], self._acc["bad_value"]))
        return (int(bad), float(value)) if int(bad) else None

    def reset(self) -> None:
        self._acc, self.count = None, 0
