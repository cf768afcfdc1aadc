"""Atomic file writes: a temporary file in the target's folder, then one rename, so a reader
(or a run killed half-way) never sees a partial file. Each temporary name is unique
(``tempfile.mkstemp``), so two writers of one file never collide, and a failed write (a full
disk) raises an ``OSError`` that names the file being written."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np


def default_file_mode() -> int:
    """The mode ``open()`` gives a new file: 0o666 less the process's umask (``mkstemp``
    alone would give 0o600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def naming(path: str | os.PathLike) -> Iterator[None]:
    """Re-raise an ``OSError`` of the block (e.g. ENOSPC, which names no file) as one that
    names ``path``, the file being written."""
    try:
        yield
    except OSError as err:
        if err.filename is not None and str(err.filename) == str(path):
            raise
        if err.errno is None:
            raise OSError(f"{err} (writing {path})") from err
        raise OSError(err.errno, f"{err.strerror or err} (writing)", str(path)) from err


def write_atomic(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it there.

    The temporary file (a unique name) is removed if ``write`` raises; the folder is created
    if needed. Raises OSError naming ``path`` when the write fails (a full disk).
    """
    path = Path(path)
    with naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        try:
            write(Path(tmp))
            os.chmod(tmp, default_file_mode())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return path


def save_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> Path:
    """``np.savez`` of ``arrays`` to ``path``, atomically (``path`` keeps its name)."""
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
    return write_atomic(path, write)


def write_text(path: str | os.PathLike, text: str) -> Path:
    return write_atomic(path, lambda tmp: tmp.write_text(text))


def write_json(path: str | os.PathLike, payload: Any, **dumps_kwargs) -> Path:
    return write_text(path, json.dumps(payload, **dumps_kwargs))
