"""One run per workdir: an exclusive lock file, ``<workdir>/lock.json``, holding PID and host.

The lock is an ``fcntl.flock`` on that file, which the kernel drops when its process dies,
so a crashed run (even ``kill -9``) never blocks the next one; the JSON content only names
the holder in the error message. A file left behind by a dead run is a stale lock: it is
taken over with a warning.

    with WorkdirLock(workdir):
        ...  # train

Training locks its workdir; ``data.synthetic.generate`` (``experiments.make_data``) locks
its output folder the same way.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from absl import logging

from mvkp_jax.errors import WorkdirInUseError

LOCK_NAME = "lock.json"


def _describe(holder: dict) -> str:
    if not holder:
        return "another process"
    since = holder.get("since")
    when = time.strftime(" since %Y-%m-%d %H:%M:%S", time.localtime(since)) if since else ""
    return f"PID {holder.get('pid')} on host {holder.get('host')}{when}"


def _read(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        holder = json.loads(os.read(fd, 4096).decode() or "{}")
        return holder if isinstance(holder, dict) else {}
    except (OSError, ValueError):
        return {}


def is_lock_file(path: Path) -> bool:
    """Whether ``path`` is a lock file this module writes: ``lock.json`` holding a PID and
    host, or still empty (a holder between creating and writing it)."""
    if path.name != LOCK_NAME or not path.is_file():
        return False
    try:
        text = path.read_text()
        holder = json.loads(text) if text.strip() else {"pid": None, "host": None}
    except (OSError, ValueError):
        return False
    return isinstance(holder, dict) and {"pid", "host"} <= set(holder)


class WorkdirLock:
    """An exclusive lock on ``workdir`` for this process (a context manager)."""

    def __init__(self, workdir: str | os.PathLike):
        self.path = Path(workdir) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> "WorkdirLock":
        """Take the lock, or raise ``WorkdirInUseError`` naming the live holder."""
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read(fd)
                os.close(fd)
                raise WorkdirInUseError(
                    f"workdir {self.path.parent} is in use by {_describe(holder)} (lock "
                    f"{self.path}): wait for that run to end or use another workdir") from None
            # The holder we waited on may have deleted the file on release; lock the live one.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        stale = _read(fd)
        if stale:
            logging.warning("taking over the stale lock of %s in %s (that process is gone)",
                            _describe(stale), self.path.parent)
        record = json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                             "since": time.time()}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, record, 0)
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock and delete the file (while still holding it, so nobody is mid-read)."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "WorkdirLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
