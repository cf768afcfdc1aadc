"""Process-wide JAX settings that the entry points (experiments, tests) opt into."""

from __future__ import annotations

import logging
import os
from pathlib import Path


def enable_compilation_cache(directory: str | os.PathLike | None = None) -> Path:
    """Persist XLA compilations across processes (``MVKP_JAX_CACHE_DIR`` or ~/.cache).

    Building a network compiles one initialiser per parameter shape; on 2 CPU cores that is
    ~30 s per model per process, and ~3 s with the cache warm.
    """
    path = Path(directory or os.environ.get("MVKP_JAX_CACHE_DIR")
                or Path.home() / ".cache" / "mvkp_jax" / "xla")
    import jax

    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


class _DropLibraryInfo(logging.Filter):
    """Drops INFO/DEBUG records logged through absl by chatty libraries (Orbax)."""

    def __init__(self, prefixes: tuple[str, ...]):
        super().__init__()
        self.prefixes = prefixes

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING or not any(
            p in record.pathname for p in self.prefixes)


def quiet_library_logs(prefixes: tuple[str, ...] = ("orbax",)) -> None:
    """Keep our own absl INFO logs (progress, evaluations) and drop Orbax's per-save INFO."""
    from absl import logging as absl_logging

    absl_logging.get_absl_handler().addFilter(_DropLibraryInfo(prefixes))


class _DropBackendProbe(logging.Filter):
    """Drops JAX's INFO "Unable to initialize backend 'tpu' / 'proxy'" lines.

    JAX probes every backend plugin it knows at start-up and logs each absent one at INFO
    (``jax._src.xla_bridge``); absl's handler shows INFO, so every run printed them. A backend
    that was asked for and fails still raises.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING or not str(record.msg).startswith(
            "Unable to initialize backend")


def quiet_backend_probe() -> None:
    """Install ``_DropBackendProbe`` on JAX's backend logger (idempotent; imports no JAX)."""
    logger = logging.getLogger("jax._src.xla_bridge")
    if not any(isinstance(f, _DropBackendProbe) for f in logger.filters):
        logger.addFilter(_DropBackendProbe())
