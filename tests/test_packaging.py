"""pyproject's ranges admit the pinned versions, and the tests run on those pins."""

import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]


def _pins() -> dict[str, str]:
    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not a 'name==version' pin"
            pins[canonicalize_name(name)] = version
    return pins


def _requirements() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in ("test", "tensorboard"):  # what `make` installs
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    return reqs


def test_every_requirement_is_pinned_inside_its_range():
    pins = _pins()
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is required but not pinned in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"constraints.txt pins {req.name}=={pins[name]}, outside pyproject's {req}"


def test_moving_apis_have_upper_caps():
    for req in _requirements():
        if canonicalize_name(req.name) in {"jax", "flax", "orbax-checkpoint"}:
            assert any(s.operator in ("<", "<=", "==", "~=") for s in req.specifier), \
                f"{req} has no upper bound"


def test_installed_direct_dependencies_are_the_pinned_ones():
    pins = _pins()
    for req in _requirements():
        installed = metadata.version(req.name)
        assert installed == pins[canonicalize_name(req.name)], \
            (f"{req.name} {installed} is installed but constraints.txt pins "
             f"{pins[canonicalize_name(req.name)]}: re-pin after the tests pass")
