"""A user-named output file, written without destroying anything on the way.

    out = output_file.resolve("pred.jsonl", overwrite=False)   # checks, before any work
    ...
    output_file.write_lines(out, lines)                         # at the end

What each kind of ``--output`` gets:

- ``-``: standard output.
- a FIFO or a character device (``/dev/null``, a terminal), directly or through a symbolic
  link: opened and written through, never renamed over.
- a regular file, or a path that does not exist yet: written to a temporary file beside it
  (the umask's mode, as ``open`` would give) and then, with ``overwrite``, renamed over it
  atomically, or, without, linked to the name exclusively, so a file that appeared there
  meanwhile is left as it is and the run refused. A symbolic link to a regular file keeps
  the link: its target is what is replaced.
- refused: a directory (or a name ending in ``/``), a block device, a socket, a symbolic link
  to nothing, an existing regular file without ``overwrite``, or a folder that cannot be
  written (found at ``resolve`` time, not after the work).
"""

from __future__ import annotations

import dataclasses
import errno
import os
import stat
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path

from mvkp_jax.atomic import default_file_mode
from mvkp_jax.errors import UserError

STDOUT = "-"
# errno values of a file system that has no hard links: fall back to an O_EXCL copy.
_NO_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV, errno.EMLINK,
             errno.ENOSYS}


class OutputError(UserError, ValueError):
    """The output cannot be written (or only by destroying something); names the path."""


@dataclasses.dataclass(frozen=True)
class Output:
    """Where the output goes.

    Attributes:
      name: the path as the user gave it (for messages).
      kind: "stdout", "stream" (a FIFO or character device, written through) or "file".
      target: what is opened ("stream") or atomically written ("file": symbolic links
        resolved); None for "stdout".
    """

    name: str
    kind: str
    target: Path | None = None


def _nearest_folder(path: Path) -> Path:
    """The closest existing ancestor of ``path`` (which ``write_lines`` would create down
    from)."""
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_writable_folder(path: Path, name: str) -> None:
    """Raise ``OutputError`` unless a file can be created beside ``path`` (tried, not
    guessed from permission bits, which root and ACLs ignore)."""
    folder = _nearest_folder(path)
    if not folder.is_dir():
        raise OutputError(f"--output={name}: {folder} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".probe.", suffix=".tmp")
    except OSError as err:
        raise OutputError(f"--output={name}: cannot create a file in {folder} "
                          f"({err.strerror})") from err
    os.close(fd)
    os.unlink(probe)


def resolve(output: str, *, overwrite: bool) -> Output:
    """Check ``output`` before any work; see the module docstring for what is refused."""
    if output == STDOUT:
        return Output(output, "stdout")
    if output.endswith(("/", os.sep)):
        raise OutputError(f"--output={output} ends in '/': give a file name")
    try:
        st = os.stat(output)  # follows symbolic links: what writing would reach
    except FileNotFoundError:
        if os.path.islink(output):
            raise OutputError(f"--output={output} is a symbolic link to nothing "
                              f"({os.readlink(output)}); give a file name") from None
        st = None
    except OSError as err:
        raise OutputError(f"--output={output}: {err.strerror}") from err
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise OutputError(f"--output={output} is a directory; give a file name")
        if stat.S_ISFIFO(st.st_mode) or stat.S_ISCHR(st.st_mode):
            return Output(output, "stream", Path(output))
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"--output={output} is neither a regular file nor a stream "
                              "(a block device or socket); give a file name")
        if not overwrite:
            raise OutputError(f"--output={output} exists; pass --overwrite to replace it")
    target = Path(os.path.realpath(output))
    check_writable_folder(target, output)
    return Output(output, "file", target)


def _write_stream(f, lines: Iterable[str]) -> None:
    for line in lines:
        f.write(line)
    f.flush()


def _link_exclusively(tmp: str, out: Output) -> None:
    """Give ``tmp`` the output's name unless something has that name by now."""
    try:
        os.link(tmp, out.target)
        return
    except FileExistsError:
        raise OutputError(f"--output={out.name} appeared while this run worked; it was left "
                          "as it is and nothing was written (pass --overwrite to replace "
                          "it)") from None
    except OSError as err:
        if err.errno not in _NO_LINKS:
            raise
    with open(tmp, "rb") as src:
        data = src.read()
    try:
        fd = os.open(out.target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, default_file_mode())
    except FileExistsError:
        raise OutputError(f"--output={out.name} appeared while this run worked; it was left "
                          "as it is and nothing was written") from None
    try:
        with os.fdopen(fd, "wb") as dst:
            dst.write(data)
            dst.flush()
            os.fsync(dst.fileno())
    except BaseException:
        os.unlink(out.target)  # created just above by this call: no partial file is left
        raise


def _replace(tmp: str, out: Output) -> None:
    """Rename ``tmp`` over the output, unless it turned into something that is not a
    regular file since ``resolve`` (a rename would destroy it)."""
    try:
        st = os.lstat(out.target)
    except FileNotFoundError:
        st = None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise OutputError(f"--output={out.name} is no longer a regular file; it was left as "
                          "it is and nothing was written")
    os.replace(tmp, out.target)


def _write_file(out: Output, lines: Iterable[str], overwrite: bool) -> None:
    out.target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.target.parent, prefix=f".{out.target.name}.",
                               suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            os.fchmod(f.fileno(), default_file_mode())
            _write_stream(f, lines)
            os.fsync(f.fileno())
        if overwrite:
            _replace(tmp, out)
        else:
            _link_exclusively(tmp, out)
    finally:
        Path(tmp).unlink(missing_ok=True)


def write_lines(out: Output, lines: Iterable[str], *, overwrite: bool) -> None:
    """Write ``lines`` (each ending in a newline) to ``out``; an ``OSError`` on the way
    (a full disk, a closed pipe) becomes an ``OutputError`` naming the output."""
    try:
        if out.kind == "stdout":
            _write_stream(sys.stdout, lines)
        elif out.kind == "stream":
            with open(out.target, "w") as f:
                _write_stream(f, lines)
        else:
            _write_file(out, lines, overwrite)
    except OutputError:
        raise
    except OSError as err:
        raise OutputError(f"cannot write --output={out.name} "
                          f"({err.strerror or err})") from err
