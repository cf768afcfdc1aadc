"""Where bundles are (a shipped one by name, or any by path), and their verified manifests.

A value with a path separator, or starting with ".", is a path; any other is the name of a
bundle shipped in ``mvkp_jax/assets/pretrained/<name>/``, else, when no shipped model has
that name, a path.
"""

from __future__ import annotations

import os
from pathlib import Path

from mvkp_jax.pretrained.manifest import (MANIFEST_FILE, BundleError, read_manifest,
                                          verify_files)

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "assets" / "pretrained"


def shipped_names(root: Path = SHIPPED_DIR) -> list[str]:
    """The names of the bundles shipped with the package (folders holding a manifest)."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / MANIFEST_FILE).is_file())


def resolve(name_or_path: str | os.PathLike) -> Path:
    """The folder of a shipped model's name, or a path (module docstring).

    Raises:
      BundleError: neither a shipped name nor an existing folder.
    """
    text = os.fspath(name_or_path)
    is_path = isinstance(name_or_path, Path) or os.sep in text or text.startswith(".")
    if not is_path and (SHIPPED_DIR / text / MANIFEST_FILE).is_file():
        return SHIPPED_DIR / text
    if Path(text).is_dir():
        return Path(text)
    shipped = shipped_names()
    raise BundleError(f"no model bundle {text!r}: not a folder, and the shipped models are "
                      f"{', '.join(shipped) if shipped else 'none (none is shipped yet)'}")


def verified_manifest(name_or_path: str | os.PathLike) -> tuple[Path, dict]:
    """(folder, manifest) of a bundle whose manifest and files pass their checksums
    (``manifest.read_manifest``, ``manifest.verify_files``)."""
    folder = resolve(name_or_path)
    manifest = read_manifest(folder)
    verify_files(folder, manifest)
    return folder, manifest
