"""What a run was computed with, so that a result that does not reproduce can be traced.

Training on XLA's CPU backend is deterministic on one machine (a resumed run repeats an
uninterrupted one bit for bit), but the same code, config and seed gave other stage-1 digits
on 2026-12-22 than on 2026-12-21 (docs/experiments/2026-12-22-stage1-drift.md). Code, config
and data code were the same; what changed is not known, because nothing recorded the machine
or a fingerprint of the rendered images. The synthetic set then proved bit-identical on one
machine and its image files different on another, with the same annotations and template
renders (docs/experiments/2026-12-23-synthetic-reproducibility.md). ``record_run``
writes the machine, the software and those fingerprints into ``<workdir>/environment.json``
at the start of every run in that workdir, and says when a resumed run's environment differs
from the one before.
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import zlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from absl import logging

from mvkp_jax import atomic

ENVIRONMENT_FILE = "environment.json"

# The packages whose versions can change a result.
PACKAGES = ("jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy", "scipy", "trimesh",
            "pyrender", "PyOpenGL", "opencv-python-headless", "ml_collections")

# CPU flags that change which kernels XLA and Mesa's llvmpipe generate.
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl",
              "avx512_vnni", "avx512_bf16", "amx_tile")


def _cpu() -> dict[str, Any]:
    """{"model", "vendor", "family", "model_number", "stepping", "simd": [flags of SIMD_FLAGS
    the CPU has]}; empty where /proc is absent. A virtual machine's model name can be just
    "AMD EPYC"; family and model number tell the microarchitecture (23/49: Zen 2, 25: Zen 3
    or 4), for which LLVM (in XLA and in Mesa's llvmpipe) tunes the code it generates."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    fields = dict(line.split(":", 1) for line in text.splitlines()[:40] if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    flags = set(fields.get("flags", "").split())
    return {"model": fields.get("model name", ""), "vendor": fields.get("vendor_id", ""),
            "family": fields.get("cpu family", ""), "model_number": fields.get("model", ""),
            "stepping": fields.get("stepping", ""),
            "simd": [f for f in SIMD_FLAGS if f in flags]}


def _versions() -> dict[str, str | None]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _source() -> dict[str, Any] | None:
    """The git commit of this package's checkout and whether it had changes; None when the
    package is not in a git checkout (an installed wheel) or git is missing."""
    here = Path(__file__).resolve().parent
    try:
        def git(*args: str) -> str:
            return subprocess.run(["git", "-C", str(here), *args], capture_output=True,
                                  text=True, check=True, timeout=10).stdout.strip()
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no", "--", "."))
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "modified": dirty}


def _opengl() -> dict[str, str] | None:
    """``render.opengl_info()``; None where no OpenGL context can be made (no EGL)."""
    try:
        from mvkp_jax import render
        return render.opengl_info()
    except Exception as err:  # noqa: BLE001 - any failure to make a context means "unknown"
        logging.warning("environment.json: no OpenGL context, so no renderer recorded (%s: %s)",
                        type(err).__name__, err)
        return None


def environment() -> dict[str, Any]:
    """The machine and software of this process: python, platform, cpu_count, cpu (model and
    SIMD flags), packages (versions), opengl (``render.opengl_info``: Mesa, which renders
    the synthetic images; None without EGL), zlib (the system library that OpenCV's
    PNG writer deflates with, so it decides the image files' bytes), xla_flags, source (git
    commit or None)."""
    return {"python": platform.python_version(), "platform": platform.platform(),
            "cpu_count": os.cpu_count(), "cpu": _cpu(), "packages": _versions(),
            "opengl": _opengl(), "zlib": zlib.ZLIB_RUNTIME_VERSION,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "source": _source()}


def _by_relative_name(paths: list[Path], root: Path) -> list[tuple[str, Path]]:
    """(path relative to ``root`` in POSIX form, path), sorted by the former: the order and
    names the fingerprints hash, the same on every file system."""
    return sorted((p.relative_to(root).as_posix(), p) for p in paths)


def fingerprint(paths: list[Path], *, root: Path) -> str:
    """sha256 over the files' paths relative to ``root`` and their bytes, in sorted order:
    equal for two copies of a data set rendered alike, different after a changed pixel."""
    digest = hashlib.sha256()
    for name, path in _by_relative_name(paths, root):
        digest.update(name.encode() + b"\0")
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        digest.update(b"\0")
    return digest.hexdigest()


def arrays_fingerprint(path: str | os.PathLike) -> str:
    """sha256 over an ``.npz`` file's arrays (names, dtypes, shapes, values): its bytes also
    hold the time it was written, which two identical renders do not share."""
    digest = hashlib.sha256()
    with np.load(path, allow_pickle=False) as f:
        for name in sorted(f.files):
            array = np.ascontiguousarray(f[name])
            digest.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
            digest.update(array.tobytes())
    return digest.hexdigest()


def pixels_fingerprint(paths: list[Path], *, root: Path) -> str:
    """sha256 over the images' paths relative to ``root`` and their decoded pixels (dtype,
    shape, values), in sorted order: what training sees. Two encoders (a PNG's deflate
    stream depends on the zlib build and its settings) can write other bytes for the same
    pixels; this fingerprint is equal for them.

    Raises:
      ValueError: naming an image that does not decode.
    """
    digest = hashlib.sha256()
    for name, path in _by_relative_name(paths, root):
        pixels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if pixels is None:
            raise ValueError(f"{path} is not a readable image")
        digest.update(f"{name}\0{pixels.dtype.str}\0{pixels.shape}\0".encode())
        digest.update(np.ascontiguousarray(pixels).tobytes())
    return digest.hexdigest()


def synthetic_set_fingerprint(root: str | os.PathLike) -> dict[str, Any]:
    """{"root", "images": sha256 of the image files' bytes (``fingerprint``), "pixels": of
    their decoded pixels (``pixels_fingerprint``), "annotations": of the arrays of
    annotations.npz, "num_images"} of a synthetic set (``data.synthetic`` format). Equal
    pixels under other bytes mean another PNG encoder, not other training data."""
    root = Path(root)
    images = [p for p in (root / "images").rglob("*") if p.is_file()]
    return {"root": str(root), "images": fingerprint(images, root=root),
            "pixels": pixels_fingerprint(images, root=root),
            "annotations": arrays_fingerprint(root / "annotations.npz"),
            "num_images": len(images)}


def differences(before: dict[str, Any], after: dict[str, Any], prefix: str = ""
                ) -> list[str]:
    """'key: before -> after' for every leaf that differs between two ``environment()``s."""
    out = []
    for key in sorted(set(before) | set(after)):
        a, b = before.get(key), after.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a} -> {b}")
    return out


def read_runs(workdir: str | os.PathLike) -> list[dict[str, Any]]:
    """The entries ``record_run`` wrote into ``workdir``, oldest first ([] if none)."""
    path = Path(workdir) / ENVIRONMENT_FILE
    if not path.exists():
        return []
    try:
        runs = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is not readable JSON ({err}): move it aside to start a new "
                         "record") from err
    if not isinstance(runs, list):
        raise ValueError(f"{path} should hold a list of runs; got {type(runs).__name__}")
    return runs


def record_run(workdir: str | os.PathLike, *, data: dict[str, Any] | None = None,
               templates: str | os.PathLike | None = None) -> dict[str, Any]:
    """Append this run's environment (and fingerprints of its data and template renders) to
    ``<workdir>/environment.json``; log a warning naming what changed when the previous run
    in the workdir had another environment. Returns the new entry.

    Args:
      data: e.g. ``synthetic_set_fingerprint(root)``; None for real data sets, which are
        too large to hash at every start.
      templates: the workdir's rendered templates ``.npz``, hashed where it exists.
    """
    runs = read_runs(workdir)
    entry: dict[str, Any] = {
        "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "environment": environment(), "data": data}
    if templates is not None and Path(templates).exists():
        entry["templates"] = arrays_fingerprint(templates)
    if runs:
        changed = differences(runs[-1].get("environment", {}), entry["environment"])
        changed += [f"{k}: changed" for k in ("data", "templates")
                    if k in runs[-1] and runs[-1][k] != entry.get(k)]
        if changed:
            logging.warning("%s was last run in another environment (%s); results may not "
                            "repeat bit for bit", workdir, "; ".join(changed))
    atomic.write_json(Path(workdir) / ENVIRONMENT_FILE, [*runs, entry], indent=2)
    return entry
