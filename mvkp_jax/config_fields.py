"""Every config field with its type, its default and its one-line meaning.

  python -m mvkp_jax.config_fields [--config=quick] [--format=text|markdown]
  python -m mvkp_jax.config_fields --format=markdown > docs/config_fields.md

The fields are the schema's: the flattened ``mvkp_jax.configs.default`` config
(``config_schema.flatten``), where an open section (``config_schema.OPEN_SECTIONS``, whose keys
are a loss's or schedule's free keyword arguments) is one field. Types and values are those of
``--config`` (a shipped config's name or a file, with any ``--config.<field>=`` override).

The meaning has one source, the comment beside the field's assignment in
``mvkp_jax/configs/default.py`` (read with ``ast`` and ``tokenize``): the comment at the end of
the assignment if it has one, else the first sentence of the comment lines right above it. A
field of the default config with neither is an error, so a new field cannot go undocumented.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import re
import sys
import tokenize
from typing import Any, Sequence

import ml_collections
from absl import app, flags

from mvkp_jax import cli, config_schema
from mvkp_jax.configs import default

FORMATS = ("text", "markdown")
DOC_COMMAND = "python -m mvkp_jax.config_fields --format=markdown > docs/config_fields.md"
NOT_IN_DEFAULT = "(not a field of mvkp_jax.configs.default)"
# A sentence ends at a full stop before a capital or a digit (so "e.g. --config" ends none).
_SENTENCE_END = re.compile(r"(?<=\.)\s+(?=[A-Z0-9])")


@dataclasses.dataclass(frozen=True)
class Field:
    """One config field: dotted ``path``, ``type`` name, ``default`` (its value as Python
    writes it) and one-line ``meaning``."""

    path: str
    type: str
    default: str
    meaning: str


def _comments(source: str) -> tuple[dict[int, str], dict[int, str]]:
    """({line: comment at the end of a code line}, {line: comment that is the whole line})."""
    lines = source.splitlines()
    trailing, whole = {}, {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            row, col = token.start
            text = token.string.lstrip("#").strip()
            (trailing if lines[row - 1][:col].strip() else whole)[row] = text
    return trailing, whole


def _target_path(node: ast.expr, root: str) -> str | None:
    """``c.data.image_size`` -> ``"data.image_size"`` (None for any other target)."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not (isinstance(node, ast.Name) and node.id == root and parts):
        return None
    return ".".join(reversed(parts))


def meanings(source: str | None = None) -> dict[str, tuple[int, str]]:
    """{field path: (line, one-line meaning)} of every commented assignment in
    ``get_config`` of ``source`` (default: ``mvkp_jax/configs/default.py``)."""
    source = inspect.getsource(default) if source is None else source
    trailing, whole = _comments(source)
    function = next(node for node in ast.parse(source).body
                    if isinstance(node, ast.FunctionDef) and node.name == "get_config")
    root = next(node.targets[0].id for node in function.body
                if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name))
    out = {}
    for node in function.body:
        if not (isinstance(node, ast.Assign) and len(node.targets) == 1):
            continue
        path = _target_path(node.targets[0], root)
        if path is None:
            continue
        ends = [trailing[row] for row in range(node.lineno, node.end_lineno + 1)
                if row in trailing]
        if ends:
            meaning = ends[0]
        else:
            row, block = node.lineno - 1, []
            while row in whole:
                block.insert(0, whole[row])
                row -= 1
            meaning = _SENTENCE_END.split(" ".join(block), maxsplit=1)[0]
        if meaning:
            out[path] = (node.lineno, meaning)
    return out


def _show(value: Any) -> str:
    """A value as a config file writes it (an open section as ``{key: value, ...}``)."""
    if isinstance(value, (ml_collections.ConfigDict, dict)):
        return "{" + ", ".join(f"{k}: {_show(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _type_name(section: ml_collections.ConfigDict, key: str) -> str:
    kind = section.get_type(key)
    if kind is tuple:
        return "tuple[" + ", ".join(type(v).__name__ for v in section[key]) + "]"
    if issubclass(kind, ml_collections.ConfigDict):
        return "dict"
    return kind.__name__


def fields(config: ml_collections.ConfigDict) -> list[Field]:
    """Every field of ``config``, in the order ``default.py`` assigns them.

    Raises:
      ValueError: a field of the default config has no comment in ``default.py``.
    """
    known = meanings()
    schema = config_schema.flatten(config_schema.as_json(config_schema.default_schema()))
    undocumented = sorted(p for p in schema if p not in known)
    if undocumented:
        raise ValueError(f"field(s) {undocumented} have no comment in "
                         "mvkp_jax/configs/default.py (module docstring)")
    rows = []
    for path in config_schema.flatten(config_schema.as_json(config)):
        *sections, key = path.split(".")
        section = config
        for name in sections:
            section = section[name]
        line, meaning = known.get(path, (sys.maxsize, NOT_IN_DEFAULT))
        rows.append((line, Field(path, _type_name(section, key), _show(section[key]), meaning)))
    return [row for _, row in sorted(rows, key=lambda r: r[0])]


def _cell(text: str) -> str:
    """``text`` for a markdown table cell: ``|`` escaped, and outside code spans ``*`` and
    ``<`` too (``m*N`` is no emphasis, ``<workdir>`` no HTML tag)."""
    parts = re.split(r"(`+[^`]*`+)", text.replace("|", "\\|"))
    return "".join(part if part.startswith("`") else
                   part.replace("*", "\\*").replace("<", "&lt;") for part in parts)


def render(rows: Sequence[Field], fmt: str, *, config_name: str) -> str:
    """``rows`` as text (``field  type  default`` lines, each with its meaning indented
    below it) or as the markdown page ``docs/config_fields.md``."""
    if fmt == "text":
        widths = [max(len(getattr(f, k)) for f in rows) for k in ("path", "type")]
        return "".join(f"{f.path.ljust(widths[0])}  {f.type.ljust(widths[1])}  {f.default}\n"
                       f"    {f.meaning}\n" for f in rows)
    if fmt != "markdown":
        raise ValueError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}")
    head = (f"# Config fields: `{config_name}`\n\n"
            f"Generated by `{DOC_COMMAND}` from `mvkp_jax/configs/default.py`: edit the "
            "comment beside a field there, not this page. `--config=quick` (or a file) "
            "prints another config's values. Any field can be set on the command line, "
            "e.g. `--config.data.image_size=64`.\n\n"
            "| field | type | default | meaning |\n|---|---|---|---|\n")
    lines = [f"| `{f.path}` | {f.type} | `{f.default}` | {_cell(f.meaning)} |\n"
             for f in rows]
    return head + "".join(lines)


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config = flags.FLAGS.config
    print(render(fields(config), flags.FLAGS.format, config_name=str(config.get("name", "?"))),
          end="")


if __name__ == "__main__":
    # Defined here, not at import: the library functions above are imported by tests and
    # tools that define flags of their own.
    cli.define_config_file("config", "default", "The config whose values are shown: a file, "
                           "or a shipped config's name (mvkp_jax.configs.NAMES).")
    flags.DEFINE_enum("format", "text", FORMATS, "text: a field per line, its meaning "
                      "below; markdown: the page "
                      "docs/config_fields.md holds.")
    flags.adopt_module_key_flags(cli)  # --verbose in --help
    cli.run(main)
