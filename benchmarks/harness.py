"""Timing, machine description and result files shared by every benchmark.

Benchmarks are not tests: they print a table and write ``--output`` (default
``runs/benchmarks/<name>.json``) as ``{"benchmark": <name>, "machine": {...}, "rows": [{"case":
..., "<impl>_us": ..., ...}]}``. The tracked ``benchmarks/results/<name>.json`` changes only
with ``--record``. Quote ratios, not absolute times: these machines are noisy.

It imports the standard library only, since the PyTorch peers import it in
``.venv-torch``; the benchmarks' flags are in ``benchmarks.bench_flags``.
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
OUTPUT_DIR = Path("runs") / "benchmarks"  # relative to the working directory, like workdirs


class OutputError(ValueError):
    """An ``--output`` path that the benchmark will not write."""


def default_output(name: str) -> Path:
    return OUTPUT_DIR / f"{name}.json"


def output_paths(name: str, output: str | os.PathLike, record: bool, *,
                 suffix: str = ".json", results_dir: Path = RESULTS_DIR) -> list[Path]:
    """Where a result goes: ``output`` (for a plot: beside it, with ``suffix``), and the
    tracked ``<results_dir>/<name><suffix>`` too when ``record``."""
    output = Path(output)
    if output.is_dir():
        raise OutputError(f"--output {output} is a directory; give a file name")
    paths = [output if suffix == ".json" else output.with_suffix(suffix)]
    if record:
        paths.append(results_dir / f"{name}{suffix}")
    return paths


def _check_replaceable(path: Path, name: str) -> None:
    """Only a missing file or an earlier result of this benchmark may be written over."""
    if path.is_dir():
        raise OutputError(f"{path} is a directory; give a file name")
    if not path.exists():
        return
    if path.suffix != ".json":  # a plot: ours if it lies beside an earlier result of ours
        if not path.with_suffix(".json").exists():
            raise OutputError(f"{path} exists and is not beside a {name} result: not "
                              "overwritten (choose another --output)")
        return _check_replaceable(path.with_suffix(".json"), name)
    try:
        previous = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        previous = None
    if not (isinstance(previous, dict) and previous.get("benchmark", name) == name
            and {"machine", "rows"} <= previous.keys()):
        raise OutputError(f"{path} exists and is not a {name} benchmark result: not "
                          "overwritten (choose another --output)")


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


def median_wall_cpu_us(fn: Callable[[], Any], *, warmup: int = 3, repeat: int = 30
                       ) -> tuple[float, float]:
    """(median wall, median process CPU) microseconds of ``fn()`` after ``warmup`` calls.

    The process CPU time (all threads) is much less sensitive than the wall time to other
    processes on a shared machine; it includes this process's spinning worker threads.
    """
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall) * 1e6, statistics.median(cpu) * 1e6


def timed_once_us(fn: Callable[[], Any]) -> float:
    """Wall time of one call (e.g. the first, compiling call) in microseconds."""
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e6


def check_outputs(name: str, output: str | os.PathLike, record: bool,
                  suffixes: tuple[str, ...] = (".json",)) -> None:
    """Fail before any timing if a result could not be written (call it first thing)."""
    for suffix in suffixes:
        for path in output_paths(name, output, record, suffix=suffix):
            _check_replaceable(path, name)


def write_results(name: str, rows: list[dict[str, Any]], extra: dict[str, Any] | None = None,
                  *, output: str | os.PathLike | None = None, record: bool = False,
                  results_dir: Path = RESULTS_DIR) -> list[Path]:
    """Write the result JSON to ``output`` (default ``runs/benchmarks/<name>.json``) and, with
    ``record``, to ``<results_dir>/<name>.json``; each atomically. Returns the paths."""
    payload: dict[str, Any] = {"benchmark": name, "machine": machine_info(), "rows": rows}
    if extra:
        payload.update(extra)
    paths = output_paths(name, output or default_output(name), record, results_dir=results_dir)
    for path in paths:
        _check_replaceable(path, name)
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")
        os.replace(tmp, path)
    return paths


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
