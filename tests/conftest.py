"""Shared pytest setup: headless rendering, a CPU-only quiet JAX, and CI that cannot pass by
skipping.

Under ``CI=true`` (or ``REQUIRE_TORCH=1``) a missing or broken ``.venv-torch`` stops the
session before any test runs. Under ``CI=true`` every skip is reported as a failure unless the
test carries ``@pytest.mark.ci_may_skip(reason=...)``, and hypothesis runs derandomised (the
``ci`` profile; ``HYPOTHESIS_PROFILE`` picks another).
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import contextlib
import fcntl
import pickle
import shutil
import subprocess
import types
from pathlib import Path

import pytest
from hypothesis import settings

from benchmarks.peers.subprocess_peer import torch_python
from mvkp_jax import runtime

# Shared by the xdist workers: each network's initialisers compile once per test session.
XLA_TEST_CACHE = runtime.enable_compilation_cache(
    Path(__file__).resolve().parents[1] / ".cache" / "xla-tests")
# ... and by the CLIs the tests run as subprocesses (they call enable_compilation_cache()).
os.environ.setdefault("MVKP_JAX_CACHE_DIR", str(XLA_TEST_CACHE))


def _flag(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")


IN_CI = _flag("CI")
TORCH_REQUIRED = IN_CI or _flag("REQUIRE_TORCH")

# A failing example in CI must fail again on a rerun, and a pass must not depend on luck.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if IN_CI else "default"))


def torch_env_problem() -> str | None:
    """Why the torch reference environment cannot be used, or None when it works."""
    python = torch_python()
    if python is None:
        return ("the torch environment is missing (.venv-torch/bin/python, or "
                "MVKP_TORCH_PYTHON): build it with `make torch-env`")
    try:
        proc = subprocess.run([str(python), "-c", "import numpy, torch"], capture_output=True,
                              text=True, timeout=300, check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"the torch environment {python} does not run ({err})"
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["no error output"]
        return (f"the torch environment {python} is broken: `import numpy, torch` failed "
                f"({tail[0]}); rebuild it with `rm -rf .venv-torch && make torch-env`")
    return None


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "ci_may_skip(reason): this test may skip under CI=true (say why)")
    if TORCH_REQUIRED and not hasattr(config, "workerinput"):  # once, not per xdist worker
        problem = torch_env_problem()
        if problem is not None:
            raise pytest.UsageError(
                f"{problem}. It is required here (CI={os.environ.get('CI', '')!r}, "
                f"REQUIRE_TORCH={os.environ.get('REQUIRE_TORCH', '')!r}): the torch parity "
                "tests must run, not skip.")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if (IN_CI and report.skipped and not hasattr(report, "wasxfail")
            and item.get_closest_marker("ci_may_skip") is None):
        longrepr = report.longrepr
        reason = longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)
        report.outcome = "failed"
        report.longrepr = (f"skipped under CI=true: {reason}\nCI must not pass by skipping: "
                           "fix the environment, or mark the test "
                           "@pytest.mark.ci_may_skip(reason=...)")
    return report


# ----------------------------------------------------------------------------- trained workdirs
# Smoke trainings that many test files read: each trained once per test run, shared by the
# xdist workers (the first to ask trains it under a file lock, the others wait and reuse it).
# They are read-only: a test that writes into one copies it first (shutil.copytree), and
# each worker checks at its end that nothing in them changed.


def _shared_root(tmp_path_factory) -> Path:
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@contextlib.contextmanager
def _exclusive(path: Path):
    with open(path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _listing(root: Path) -> dict[str, tuple[int, int]]:
    return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


def _trained_once(tmp_path_factory, name: str, config):
    """``pipeline.train_and_evaluate(config, <shared>/name)`` once per test run: a namespace
    of the config, the workdir and the report train_and_evaluate returned (kept as it was
    returned, not re-read from the workdir)."""
    from mvkp_jax import pipeline

    root = _shared_root(tmp_path_factory)
    workdir, done = root / f"trained_{name}", root / f"trained_{name}.report.pkl"
    with _exclusive(root / f"trained_{name}.lock"):
        if not done.exists():
            if workdir.exists():  # a half-trained one of a worker that failed
                shutil.rmtree(workdir)
            report = pipeline.train_and_evaluate(config, workdir)
            done.with_suffix(".tmp").write_bytes(pickle.dumps(report))
            os.replace(done.with_suffix(".tmp"), done)
        report = pickle.loads(done.read_bytes())
    before = _listing(workdir)
    yield types.SimpleNamespace(config=config, workdir=workdir, report=report)
    changed = sorted(k for k in before.keys() | _listing(workdir).keys()
                     if before.get(k) != _listing(workdir).get(k))
    assert not changed, (f"a test wrote into the shared trained workdir {workdir} (copy it "
                         f"with shutil.copytree first): {changed[:10]}")


@pytest.fixture(scope="session")
def smoke_trained(tmp_path_factory):
    """The smoke config (method) trained and evaluated: ``.config``, ``.workdir``,
    ``.report``. Read-only (copy it with shutil.copytree to change it)."""
    from experiments.configs import smoke

    yield from _trained_once(tmp_path_factory, "smoke", smoke.get_config())


@pytest.fixture(scope="session")
def smoke_baseline_trained(tmp_path_factory):
    """The smoke config as the baseline, 2 + 2 steps, trained and evaluated (as
    ``smoke_trained``)."""
    from experiments.configs import smoke

    config = smoke.get_config()
    config.method = "baseline"
    config.descriptor.steps = config.pose.steps = 2
    yield from _trained_once(tmp_path_factory, "smoke_baseline", config)
