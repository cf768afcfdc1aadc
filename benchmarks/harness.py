"""Timing, machine description and result files shared by every benchmark.

Benchmarks are not tests: they print a table and write ``benchmarks/results/<name>.json`` as
``{"machine": {...}, "rows": [{"case": ..., "<impl>_us": ..., ...}]}``. Quote ratios, not
absolute times: these machines are noisy.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Callable, Iterable

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on."""
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
    }
    try:
        import jax

        info["jax"] = jax.__version__
        info["jax_backend"] = jax.default_backend()
    except ImportError:
        pass
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


def median_us(fn: Callable[[], Any], *, warmup: int = 3, repeat: int = 30,
              min_seconds: float = 0.0) -> float:
    """Median wall time of ``fn()`` in microseconds after ``warmup`` calls.

    ``fn`` must block until its result is ready (call ``block_until_ready`` inside it).
    Runs at least ``repeat`` times and at least ``min_seconds`` in total.
    """
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < repeat or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def timed_once_us(fn: Callable[[], Any]) -> float:
    """Wall time of one call (e.g. the first, compiling call) in microseconds."""
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e6


def write_results(name: str, rows: list[dict[str, Any]], extra: dict[str, Any] | None = None,
                  results_dir: Path = RESULTS_DIR) -> Path:
    """Write ``<results_dir>/<name>.json`` and return its path."""
    results_dir.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {"machine": machine_info(), "rows": rows}
    if extra:
        payload.update(extra)
    path = results_dir / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)
    return path


def format_table(rows: Iterable[dict[str, Any]]) -> str:
    """Plain-text table of result rows (floats to 3 significant figures)."""
    rows = list(rows)
    if not rows:
        return "(no rows)"
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3g}"
        return "" if v is None else str(v)

    table = [keys] + [[cell(r.get(k)) for k in keys] for r in rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(keys))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths)) for line in table)
