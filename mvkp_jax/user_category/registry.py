"""Which user categories the library knows: the folders on ``MVKP_CATEGORY_PATH``.

``MVKP_CATEGORY_PATH`` holds folders separated by ``os.pathsep`` (``:`` on Linux), as
``PATH`` does; each is a category folder (it holds ``category.json``) or a folder of
category folders. The first folder that defines a name wins. ``register(folder)`` puts a
folder in front of the variable of this process, so that worker processes (the synthetic
set's renderers) and subprocesses find it too.

``keypoints.get_schema``, ``shapes.get_family`` and ``shapes.template_instance`` look a
name that is not built in up here (``find_schema``, ``family``). A folder that cannot be
read is skipped with a warning.
"""

from __future__ import annotations

import functools
import os
import warnings
from pathlib import Path

from mvkp_jax.keypoints import KeypointSchema
from mvkp_jax.user_category import definition as definition_lib
from mvkp_jax.user_category.definition import CategoryDefinition

ENV_VAR = "MVKP_CATEGORY_PATH"


def category_folders(path_value: str | None = None) -> list[Path]:
    """The category folders named by ``path_value`` (default: the variable's value)."""
    value = os.environ.get(ENV_VAR, "") if path_value is None else path_value
    out: list[Path] = []
    for entry in (e for e in value.split(os.pathsep) if e.strip()):
        root = Path(entry).expanduser()
        if (root / definition_lib.DEFINITION_FILE).is_file():
            out.append(root.resolve())
        elif root.is_dir():
            out += sorted(p.resolve() for p in root.iterdir()
                          if (p / definition_lib.DEFINITION_FILE).is_file())
    return out


def _stamp(folders: list[Path]) -> tuple:
    stamps = []
    for f in folders:
        try:
            stamps.append((str(f), (f / definition_lib.DEFINITION_FILE).stat().st_mtime_ns))
        except OSError:
            stamps.append((str(f), None))
    return tuple(stamps)


@functools.lru_cache(maxsize=8)
def _read_all(stamp: tuple) -> dict[str, CategoryDefinition]:
    found: dict[str, CategoryDefinition] = {}
    for folder, _ in stamp:
        try:
            d = definition_lib.read_definition(folder)
        except (OSError, ValueError) as err:
            warnings.warn(f"{ENV_VAR}: skipped {folder}: {err}", stacklevel=3)
            continue
        found.setdefault(d.name, d)
    return found


def definitions() -> dict[str, CategoryDefinition]:
    """Every registered user category by name."""
    return _read_all(_stamp(category_folders()))


def find(name: str) -> CategoryDefinition | None:
    """The registered category ``name``, or None."""
    return definitions().get(name)


def find_schema(name: str) -> KeypointSchema | None:
    """The schema of the registered category ``name``, or None."""
    d = find(name)
    return None if d is None else d.schema


@functools.lru_cache(maxsize=16)
def _family(root: str, version: int):
    from mvkp_jax.shapes import Family  # here: ``shapes`` imports this module lazily
    from mvkp_jax.user_category import family as family_lib

    d = definition_lib.read_definition(root)
    return Family(d.name, functools.partial(family_lib.sample_params, d),
                  functools.partial(family_lib.build, d), dict(family_lib.TEMPLATE_PARAMS),
                  family_lib.STYLE.of, family_lib.STYLE.names, family_lib.STYLE.held_out,
                  version)


def family(name: str):
    """The ``shapes.Family`` of the registered category ``name``, or None."""
    d = find(name)
    return None if d is None else _family(str(d.root), d.version)


def families() -> dict:
    """Every registered category's ``Family`` by name."""
    return {name: _family(str(d.root), d.version) for name, d in definitions().items()}


def register(folder: str | Path) -> CategoryDefinition:
    """Read the category folder ``folder`` and put it first on ``MVKP_CATEGORY_PATH`` (of
    this process and those it starts). Returns its definition."""
    d = definition_lib.read_definition(folder)
    current = [e for e in os.environ.get(ENV_VAR, "").split(os.pathsep) if e]
    os.environ[ENV_VAR] = os.pathsep.join([str(d.root), *[e for e in current
                                                          if Path(e).resolve() != d.root]])
    return d
