"""Run ``python -m experiments.<tool> ARGS`` many times without paying the interpreter's
start-up each time: one warm helper process imports JAX, Flax, Orbax, absl and the library
once (never initialising a JAX backend), then forks one child per run. Each child is a real
process started like ``python -m``: the tool module is executed afresh as ``__main__`` (so
its flags are defined and parsed from its own ``sys.argv``), its file descriptors 0/1/2 are
/dev/null and two files, and its exit status is the test's to read. Only the imports of
already-loaded library modules are shared.

    runs = cli_fork.run_many([("train", ["--workdirr=x"]), ...], workers=2)
    runs[0].returncode, runs[0].stderr

``test_cli_fuzz.py`` checks that a forked run and a plain ``python -m`` subprocess give the
same exit status and stderr.
"""

from __future__ import annotations

import atexit
import json
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Heavy imports the tools share. None may define an absl flag (Orbax does: it is left to the
# tools that import it), or a forked tool would know flags that its ``python -m`` run does
# not; the helper checks this, and the tools themselves are not imported (flags at import).
PRELOAD = ("numpy", "cv2", "scipy.stats", "scipy.spatial", "trimesh", "pyrender", "jax",
           "jax.numpy", "flax.nnx", "optax", "ml_collections.config_flags", "absl.logging",
           "mvkp_jax.render", "mvkp_jax.data.synthetic", "mvkp_jax.shapes",
           "mvkp_jax.bootstrap", "mvkp_jax.scoring")

# ----------------------------------------------------------------------------- helper side


def _child(request: dict) -> None:
    """In the forked child: become ``python -m experiments.<module> <args>``; never returns."""
    import runpy
    import signal
    import traceback

    code = 1
    try:
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
            out = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(out, fd)
        sys.stdin = open(0, closefd=False)  # noqa: SIM115
        sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
        os.chdir(request["cwd"])
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(int(request["timeout"]))
        sys.argv = ["-m", *request["args"]]  # runpy puts the module's file in argv[0]
        try:
            runpy.run_module(f"experiments.{request['module']}", run_name="__main__",
                             alter_sys=True)
            code = 0
        except SystemExit as exit_:
            if exit_.code is None:
                code = 0
            elif isinstance(exit_.code, int):
                code = exit_.code
            else:
                print(exit_.code, file=sys.stderr)
                code = 1
        except BaseException:  # as the interpreter does for an uncaught exception
            traceback.print_exc()
            code = 1
        atexit._run_exitfuncs()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _serve() -> None:
    """Read batches (one JSON line each), answer each request's exit status (JSON lines)."""
    import importlib

    sys.path[0] = str(REPO)  # as ``python -m`` from the repository root (not tests/)
    from absl import app, flags  # noqa: F401

    import mvkp_jax.cli  # noqa: F401  (every tool's, with its --verbose)

    defined = set(flags.FLAGS)
    for name in PRELOAD:
        importlib.import_module(name)
        extra = sorted(set(flags.FLAGS) - defined)
        if extra:
            raise RuntimeError(f"importing {name} defines the absl flags {extra}")
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        batch = json.loads(line)
        pending = list(enumerate(batch["requests"]))
        running: dict[int, int] = {}
        while pending or running:
            while pending and len(running) < batch["workers"]:
                index, request = pending.pop(0)
                pid = os.fork()
                if pid == 0:
                    _child(request)
                running[pid] = index
            pid, status = os.wait()
            index = running.pop(pid)
            print(json.dumps({"index": index, "returncode": os.waitstatus_to_exitcode(status)}),
                  flush=True)


# ----------------------------------------------------------------------------- test side


class _Helper:
    def __init__(self, env: dict[str, str]):
        self.log = tempfile.NamedTemporaryFile(  # noqa: SIM115
            "w+", prefix="cli_fork_", suffix=".log")
        self.proc = subprocess.Popen([sys.executable, __file__], cwd=REPO, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.log, text=True)
        ready = self.proc.stdout.readline()
        if not ready:
            self.log.seek(0)
            raise RuntimeError(f"cli_fork helper did not start:\n{self.log.read()[-3000:]}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


_HELPERS: dict[tuple, _Helper] = {}
_LOCK = threading.Lock()


def _helper(env: dict[str, str]) -> _Helper:
    """The warm helper for ``env``; at most one is kept (each holds a few hundred MB)."""
    key = tuple(sorted(env.items()))
    if key not in _HELPERS or _HELPERS[key].proc.poll() is not None:
        _close_all()
        _HELPERS[key] = _Helper(env)
    return _HELPERS[key]


@atexit.register
def _close_all() -> None:
    while _HELPERS:
        _HELPERS.popitem()[1].close()


def run_many(runs: list[tuple[str, list[str]]], *, env: dict[str, str] | None = None,
             workers: int = 2, timeout: float = 300,
             cwd: Path = REPO) -> list[subprocess.CompletedProcess]:
    """``python -m experiments.<module> *args`` for each ``(module, args)``, ``workers`` at a
    time, in forked children of a warm helper (module docstring); in order of ``runs``."""
    env = dict(os.environ if env is None else env)
    with _LOCK, tempfile.TemporaryDirectory(prefix="cli_fork_") as tmp:
        helper = _helper(env)
        requests = [{"module": module, "args": [str(a) for a in args], "cwd": str(cwd),
                     "timeout": timeout, "stdout": f"{tmp}/{i}.out", "stderr": f"{tmp}/{i}.err"}
                    for i, (module, args) in enumerate(runs)]
        helper.proc.stdin.write(json.dumps({"requests": requests, "workers": workers}) + "\n")
        helper.proc.stdin.flush()
        codes: dict[int, int] = {}
        while len(codes) < len(requests):
            line = helper.proc.stdout.readline()
            if not line:
                helper.log.seek(0)
                raise RuntimeError(f"cli_fork helper died:\n{helper.log.read()[-3000:]}")
            answer = json.loads(line)
            codes[answer["index"]] = answer["returncode"]
        return [subprocess.CompletedProcess(
            [sys.executable, "-m", f"experiments.{r['module']}", *r["args"]], codes[i],
            Path(r["stdout"]).read_text(errors="replace"),
            Path(r["stderr"]).read_text(errors="replace")) for i, r in enumerate(requests)]


def run(module: str, args: list[str], **kwargs) -> subprocess.CompletedProcess:
    """One run of ``run_many``."""
    return run_many([(module, args)], **kwargs)[0]


if __name__ == "__main__":
    _serve()
