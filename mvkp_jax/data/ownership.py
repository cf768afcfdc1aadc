"""Which output folders a generator may write into, and which files in them it may delete.

A folder is the generator's when it is missing, empty, or holds the ``meta.json`` the
generator writes (``{"tool": <name>, ...}``). Anything else belongs to the user: the
generator refuses it before writing a byte. Inside its own folder a generator deletes only
files whose names follow its own naming scheme, so a user's file dropped there survives.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Callable

from mvkp_jax.errors import DirectoryNotOwnedError


def read_owned_meta(root: Path, tool: str, *,
                    legacy: Callable[[dict], bool] = lambda meta: False,
                    ignore: Callable[[Path], bool] = lambda path: False
                    ) -> dict[str, Any] | None:
    """``root/meta.json`` of a folder ``tool`` made, or None for a missing or empty folder.

    ``legacy(meta)`` accepts metas written before the ``tool`` field existed; a file for which
    ``ignore(path)`` holds (a live run's lock file) does not make a folder non-empty.
    Raises:
      DirectoryNotOwnedError: ``root`` is a file, a non-empty folder without such a
        meta.json, or holds a meta.json that another program wrote.
    """
    if not root.exists():
        return None
    if not root.is_dir():
        raise DirectoryNotOwnedError(f"{root} is a file, not a folder: choose a new folder")
    names = sorted(p.name for p in root.iterdir() if not ignore(p))
    if not names:
        return None
    meta_path = root / "meta.json"
    if "meta.json" not in names:
        shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
        raise DirectoryNotOwnedError(
            f"{root} is not empty ({shown}) and was not made by this tool (no meta.json): "
            "nothing was written; choose an empty or new folder")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        meta = None
    if not isinstance(meta, dict) or not (meta.get("tool") == tool or legacy(meta)):
        raise DirectoryNotOwnedError(
            f"{meta_path} was not written by this tool: nothing was written; choose an empty "
            "or new folder")
    return meta


def remove_matching(folder: Path, pattern: str) -> int:
    """Delete the files directly in ``folder`` whose names fully match ``pattern``.

    ``folder`` itself goes too if that leaves it empty. Returns the number of files deleted.
    """
    if not folder.is_dir():
        return 0
    regex, count = re.compile(pattern), 0
    for path in folder.iterdir():
        if path.is_file() and not path.is_symlink() and regex.fullmatch(path.name):
            path.unlink()
            count += 1
    if not any(folder.iterdir()):
        folder.rmdir()
    return count
