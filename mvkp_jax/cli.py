"""How every entry point ends on a user error: one line on stderr and exit status 2.

    from mvkp_jax import cli
    ...
    if __name__ == "__main__":
        cli.run(main)

User errors are bad flags or flag values, unknown config fields, config files that do not
load, missing or unusable paths, configs or workdirs that do not fit, a workdir in use and
corrupt checkpoints (``mvkp_jax.errors.UserError``, ``OSError``, ``app.UsageError``). They
print ``<program>: error: <message>``. Anything else is a bug and keeps its traceback;
``--verbose`` shows the traceback of a user error too.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Callable, NoReturn, Sequence

from absl import app, flags
from ml_collections.config_flags import config_flags as config_flags_impl

from mvkp_jax.errors import UserError

EXIT_USER_ERROR = 2
USER_ERRORS = (UserError, OSError, app.UsageError, flags.Error)

_VERBOSE = flags.DEFINE_bool("verbose", False,
                             "Show the traceback of user errors (bad flags, paths, configs).")


def _program() -> str:
    return Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "mvkp_jax"


def one_line(err: BaseException) -> str:
    """The error's message on one line (a KeyError's quotes dropped)."""
    text = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
    return " ".join(str(text).split()) or type(err).__name__


def fail(message: str) -> NoReturn:
    """Print ``<program>: error: <message>`` on stderr and exit with status 2."""
    print(f"{_program()}: error: {message}", file=sys.stderr, flush=True)
    sys.exit(EXIT_USER_ERROR)


def _verbose(argv: Sequence[str]) -> bool:
    return any(a in ("--verbose", "--verbose=true", "--verbose=True") for a in argv)


# Why a --config.<field> that names a loss's keyword argument can be unknown.
LOSS_KWARGS_HINT = ("a loss given by import path has no loss_kwargs section to set from the "
                    "command line: add it in a config file, c.descriptor.loss_kwargs.<callable> "
                    "= ml_collections.ConfigDict({...})")


def _unknown_config_field(argv: Sequence[str], err: BaseException) -> NoReturn:
    bad = [a.split("=")[0] for a in argv[1:] if a.startswith("--config.")]
    hint = ("; " + LOSS_KWARGS_HINT) if any(".loss_kwargs." in b for b in bad) else ""
    fail(f"unknown config field among {bad} ({one_line(err).strip(chr(34) + chr(39))}){hint}")


def parse_flags(argv: Sequence[str]) -> list[str]:
    """absl flag parsing whose failures (unknown flags, bad values, an unknown
    ``--config.<field>``, a config file that does not load) end as one line."""
    try:
        return flags.FLAGS(list(argv))
    except flags.Error as err:
        if _verbose(argv):
            raise
        fail(one_line(err))
    except (AttributeError, KeyError) as err:  # ml_collections: an unknown --config.<field>
        if _verbose(argv):
            raise
        _unknown_config_field(argv, err)
    except (OSError, SyntaxError, ImportError) as err:  # a --config file that does not load
        if _verbose(argv):
            raise
        fail(f"config file does not load: {one_line(err)}")


def config_path(spec: str) -> str:
    """A ``--config`` value as a file path: a shipped config's bare name (``quick``, or
    ``quick:smoke`` with its ``get_config`` argument) becomes its file in
    ``mvkp_jax.configs``; anything else (a path) is returned as given."""
    from mvkp_jax import configs

    name, colon, arg = spec.partition(":")
    if name in configs.NAMES:
        return str(Path(configs.__file__).parent / f"{name}.py") + colon + arg
    return spec


class _ConfigParser(config_flags_impl.ConfigFileFlagParser):
    """``ConfigFileFlagParser`` that also takes a shipped config's bare name."""

    def parse(self, path):
        return super().parse(config_path(path))


def define_config_file(name: str, default: str, help_string: str, *,
                       lock_config: bool = True, **kwargs):
    """``config_flags.DEFINE_config_file`` whose value is a config file's path or a shipped
    config's name (``config_path``). Without ``--<name>=...`` on the command line it applies
    the ``--<name>.<field>`` overrides to the default while defining the flag, at import: an
    unknown field there is one line too."""
    try:
        # As DEFINE_config_file builds its flag, with the parser swapped (ml_collections 1.x).
        flag = config_flags_impl._ConfigFlag(  # noqa: SLF001
            parser=_ConfigParser(name=name, lock_config=lock_config),
            serializer=flags.ArgumentSerializer(), name=name, default=default,
            help_string=help_string, flag_values=flags.FLAGS, **kwargs)
        return flags.DEFINE_flag(flag, flags.FLAGS)
    except (AttributeError, KeyError) as err:
        if _verbose(sys.argv):
            raise
        _unknown_config_field(sys.argv, err)


def guard(main: Callable[[list[str]], object]) -> Callable[[list[str]], object]:
    """``main`` with user errors turned into one line and exit status 2."""
    @functools.wraps(main)
    def wrapped(argv):
        try:
            return main(argv)
        except USER_ERRORS as err:
            if _VERBOSE.value:
                raise
            fail(one_line(err))
    return wrapped


def run(main: Callable[[list[str]], object]) -> None:
    """``absl.app.run`` with one-line user errors (module docstring)."""
    app.run(guard(main), flags_parser=parse_flags)


def table_outputs(output: str, overwrite: bool) -> tuple[Path, Path]:
    """The markdown ``output`` of a table-writing tool and its ``.json`` twin, refused
    (``app.UsageError``) when not ``.md`` or, without ``overwrite``, when either exists."""
    md = Path(output)
    outputs = (md, md.with_suffix(".json"))
    if md.suffix != ".md":
        raise app.UsageError(f"--output must end in .md; got {md}")
    if not overwrite and any(p.exists() for p in outputs):
        raise app.UsageError(f"{' or '.join(map(str, outputs))} exists (--overwrite replaces it)")
    return outputs


def existing_workdirs(workdirs: Sequence[str]) -> None:
    """Refuse (``app.UsageError``) any of ``--workdirs`` that is not a trained workdir."""
    from mvkp_jax.workdir import load_config

    for workdir in workdirs:
        if not Path(workdir).is_dir():
            raise app.UsageError(f"--workdirs: {workdir} is not a directory")
        load_config(workdir)  # a workdir at all? (before anything is written there)


def write_table(outputs: tuple[Path, Path], results: dict, title: str, table: str) -> None:
    """Write a tool's ``results`` (JSON) and markdown ``table`` under ``# title`` atomically
    to ``table_outputs``' paths, and print the table."""
    from mvkp_jax import atomic

    outputs[0].parent.mkdir(parents=True, exist_ok=True)
    atomic.write_json(outputs[1], results, indent=2)
    atomic.write_text(outputs[0], f"# {title}\n\n" + table)
    print(table)
