"""The absl flags the benchmarks share: ``--output`` and ``--record``, shape lists
(``--shapes=8x56x64,16x28x64``) and the hyphenated spellings of the recorded commands.

Each benchmark is an absl main run by ``mvkp_jax.cli.run`` (a bad flag or output path is one
line and exit status 2). Its ``define_flags(flag_values)`` is called only when it runs as
``python -m benchmarks.<name>``, so that tests and other tools can import it beside commands
with flags of the same names; ``parse_flags`` parses them apart from ``flags.FLAGS`` (tests).
"""

from __future__ import annotations

import os
import re
from typing import Any, Callable, Sequence

from absl import app, flags

from benchmarks import harness


def check_outputs(name: str, output: str | os.PathLike, record: bool,
                  suffixes: tuple[str, ...] = (".json",)) -> None:
    """``harness.check_outputs`` with its refusal as a usage error (one line, status 2)."""
    try:
        harness.check_outputs(name, output, record, suffixes)
    except harness.OutputError as err:
        raise app.UsageError(str(err)) from err


def define_output_flags(name: str, flag_values: flags.FlagValues) -> None:
    """``--output`` and ``--record`` of benchmark ``name``."""
    flags.DEFINE_string("output", str(harness.default_output(name)), "Result JSON.",
                        flag_values=flag_values)
    flags.DEFINE_bool("record", False, f"Also write the tracked benchmarks/results/{name}.json.",
                      flag_values=flag_values)


def define_old_spellings(flag_values: flags.FlagValues, *names: str) -> None:
    """``--sync-dispatch`` for ``--sync_dispatch``: the spelling of the recorded commands
    (RESULTS.md, docs/experiments/) from before the benchmarks took absl flags."""
    for name in names:
        flags.DEFINE_alias(name.replace("_", "-"), name, flag_values=flag_values)


def parse_flags(define_flags: Callable[[flags.FlagValues], None], argv: Sequence[str]
                ) -> flags.FlagValues:
    """A benchmark's flags, defined on a fresh ``FlagValues`` and parsed from ``argv``
    (without the program name); raises ``flags.Error`` as absl does."""
    flag_values = flags.FlagValues()
    define_flags(flag_values)
    flag_values(["benchmark", *argv])
    return flag_values


def format_shape(shape: tuple[int, ...], stride: bool = False) -> str:
    """(8, 56, 64) -> "8x56x64"; with ``stride``, (11, 224, 3, 64, 7, 2) -> "11x224x3x64x7/2"."""
    if stride:
        *dims, step = shape
        return "x".join(map(str, dims)) + ("" if step == 1 else f"/{step}")
    return "x".join(map(str, shape))


class ShapesParser(flags.ArgumentParser):
    """A comma-separated list of distinct shapes, each its ``dims`` (names: "batch", "side",
    ...) as positive integers joined by ``x`` (``8x56x64``); with ``stride``, optionally
    ``/<stride>`` after it (one more integer, 1 when absent). Parses to a list of int tuples."""

    def __init__(self, dims: Sequence[str], example: str, *, stride: bool = False):
        self.dims, self.stride = tuple(dims), stride
        self.form = " x ".join(self.dims) + (" [/ stride]" if stride else "")
        self.example = example
        self.syntactic_help = f"comma-separated {self.form}, e.g. {example}"
        self._pattern = re.compile("x".join([r"([0-9]+)"] * len(self.dims))
                                   + (r"(?:/([0-9]+))?" if stride else ""))

    def _one(self, item: str) -> tuple[int, ...]:
        match = self._pattern.fullmatch(item.strip())
        values = [] if match is None else [int(g) for g in match.groups() if g is not None]
        if match is None or 0 in values:
            raise ValueError(f"shape {item.strip()!r} is not {self.form} (positive integers, "
                             f"e.g. {self.example})")
        return tuple(values) + ((1,) if self.stride and len(values) == len(self.dims) else ())

    def parse(self, argument: Any) -> list[tuple[int, ...]]:
        if isinstance(argument, str):
            shapes = [self._one(item) for item in argument.split(",")] if argument.strip() else []
        else:
            shapes = [tuple(int(v) for v in s) for s in argument]
        if not shapes:
            raise ValueError(f"give at least one shape ({self.syntactic_help})")
        twice = sorted({format_shape(s, self.stride) for s in shapes if shapes.count(s) > 1})
        if twice:
            raise ValueError(f"shape(s) {', '.join(twice)} given twice")
        return shapes

    def flag_type(self) -> str:
        return "shape list"


class ShapesSerializer(flags.ArgumentSerializer):
    def __init__(self, stride: bool = False):
        self.stride = stride

    def serialize(self, value: Sequence[tuple[int, ...]]) -> str:
        return ",".join(format_shape(tuple(s), self.stride) for s in value)


def define_shapes(name: str, default: str | None, help_string: str, dims: Sequence[str],
                  flag_values: flags.FlagValues, *, example: str | None = None,
                  stride: bool = False) -> None:
    """A ``ShapesParser`` flag: ``--<name>=8x56x64,16x28x64``; ``default`` as it is written
    (None: the benchmark's own list, which ``example`` then illustrates)."""
    parser = ShapesParser(dims, example or default.split(",")[0], stride=stride)
    flags.DEFINE(parser, name, default, help_string, flag_values=flag_values,
                 serializer=ShapesSerializer(stride))
