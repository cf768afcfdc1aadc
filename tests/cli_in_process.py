"""Run a command's absl ``main`` in this process, as ``mvkp_jax.cli.run`` would: parse the
flags, call ``cli.guard(main)``, give back the exit status, and leave the flags unparsed."""

from __future__ import annotations

from typing import Callable

from absl import flags

from mvkp_jax import cli


def run_main(main: Callable, program: str, args) -> int:
    """``python -m <program> ARGS`` in-process: the exit status (0 when main returns)."""
    flags.FLAGS.unparse_flags()
    try:
        argv = flags.FLAGS([program, *map(str, args)])
        try:
            cli.guard(main)(argv)
            return 0
        except SystemExit as exit_:
            return exit_.code
    finally:
        flags.FLAGS.unparse_flags()
