"""Shared pytest setup: headless rendering and a CPU-only, quiet JAX."""

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from pathlib import Path  # noqa: E402

from mvkp_jax import runtime  # noqa: E402

# Shared by the xdist workers: each network's initialisers compile once per test session.
runtime.enable_compilation_cache(Path(__file__).resolve().parents[1] / ".cache" / "xla-tests")
