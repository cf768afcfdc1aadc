"""A deterministic point at which a test SIGKILLs a child process (no wall-clock races).

The child calls ``pause_here(cue)`` at the chosen point: it writes the file ``cue`` (the
parent's signal, written atomically) and sleeps until it is killed. The parent runs
``wait_then_kill(proc, cue)``.
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path


def pause_here(cue: str | Path, note: str = "") -> None:
    """Tell the parent that the kill point is reached, then wait to be killed."""
    cue = Path(cue)
    tmp = cue.with_name(cue.name + ".tmp")
    tmp.write_text(note)
    tmp.replace(cue)
    while True:
        time.sleep(3600)


def wait_then_kill(proc: subprocess.Popen, cue: str | Path, *, timeout: float = 600.0,
                   log: str | Path | None = None) -> str:
    """SIGKILL ``proc`` once it has written ``cue``; returns the note the child wrote.

    Raises:
      AssertionError: the child exited before its kill point, or did not reach it within
        ``timeout`` seconds (its log's tail is included).
    """
    cue = Path(cue)
    deadline = time.monotonic() + timeout
    try:
        while not cue.exists():
            code = proc.poll()
            if code is not None or time.monotonic() > deadline:
                tail = Path(log).read_text()[-3000:] if log and Path(log).exists() else ""
                what = (f"exited with {code}" if code is not None
                        else f"did not reach it in {timeout:.0f} s")
                raise AssertionError(f"the child {what} before its kill point:\n{tail}")
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
    return cue.read_text()
