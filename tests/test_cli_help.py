"""Entry points start quietly and their --help shows the docstring intact and every flag."""

import logging
import re
import subprocess
import sys
from pathlib import Path

import pytest

import cli_fork
from mvkp_jax import runtime

REPO = Path(__file__).resolve().parents[1]
MODULES = ["train", "evaluate", "predict", "make_data", "demo", "sweep", "analyze",
           "from_mesh"]


def _docstring_lines(source: str) -> list[str]:
    """The module docstring's lines as written in the file (backslashes and all)."""
    match = re.match(r'\s*r?"""(.*?)"""', source, re.DOTALL)
    assert match, "no module docstring"
    return [line.rstrip() for line in match.group(1).splitlines() if line.strip()]


@pytest.fixture(scope="module")
def helps():
    """``python -m experiments.<module> --help`` of every module, each a real process forked
    from a warm interpreter (``cli_fork``; ``test_forked_helpfull_is_what_python_m_gives``)."""
    return dict(zip(MODULES, cli_fork.run_many([(m, ["--help"]) for m in MODULES],
                                               timeout=300)))


@pytest.mark.parametrize("module", MODULES)
def test_help_shows_the_docstring_and_every_flag(helps, module):
    source = (REPO / "experiments" / f"{module}.py").read_text()
    out = helps[module]
    # absl's --help exits with status 1 after printing the usage to stdout.
    assert out.returncode in (0, 1) and "flags:" in out.stdout, out.stderr[-2000:]
    printed = [line.rstrip() for line in out.stdout.splitlines()]
    for line in _docstring_lines(source):
        assert line in printed, f"--help of {module} lost the docstring line {line!r}"
    helps = dict(re.findall(r"^  --(?:\[no\])?(\w+):(.*)$", out.stdout, re.MULTILINE))
    defined = re.findall(r"DEFINE_\w+\(\s*\"(\w+)\"", source)
    assert defined, f"{module} defines no flags?"
    for name in defined:
        assert name in helps, f"--{name} missing from --help of {module}"
        assert helps[name].strip(), f"--{name} of {module} has no help text"


@pytest.mark.parametrize("module", ["make_data", "train", "evaluate", "sweep"])
def test_forked_helpfull_is_what_python_m_gives(module):
    """``cli_fork``'s warm interpreter defines no flag of its own and hides no import-time
    output: ``--helpfull`` (every defined flag of every module) prints the same stdout and
    stderr as a plain ``python -m`` run (the tools of ``test_cli_fuzz.py``'s table)."""
    real = subprocess.run([sys.executable, "-m", f"experiments.{module}", "--helpfull"],
                          cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    forked = cli_fork.run(module, ["--helpfull"], timeout=300)
    assert forked.returncode != -14, "the forked run was stopped at its time limit"
    assert "flags:" in real.stdout and "--helpfull" in real.stdout, real.stderr[-2000:]
    assert (forked.returncode, forked.stdout, forked.stderr) == (
        real.returncode, real.stdout, real.stderr)


def test_backend_probe_lines_are_dropped_and_nothing_else():
    filt = runtime._DropBackendProbe()

    def record(level, msg):
        return logging.LogRecord("jax._src.xla_bridge", level, "xla_bridge.py", 1, msg, (),
                                 None)

    assert not filt.filter(record(logging.INFO, "Unable to initialize backend 'tpu': no"))
    assert not filt.filter(record(logging.INFO, "Unable to initialize backend 'proxy': x"))
    assert filt.filter(record(logging.WARNING, "Unable to initialize backend 'cuda': x"))
    assert filt.filter(record(logging.INFO, "Platform 'cpu' is experimental"))


def test_an_absl_program_starts_without_backend_info_lines():
    code = ("from absl import app\nimport mvkp_jax, jax\n"
            "app.run(lambda argv: print(len(jax.devices())))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, check=False,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.strip()) >= 1
    assert "Unable to initialize backend" not in out.stderr, out.stderr
