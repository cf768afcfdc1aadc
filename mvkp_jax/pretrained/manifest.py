"""A model bundle's manifest (``model.json``): its checksums, its format and the code it needs.

The manifest lists every other file of the bundle with its size and SHA-256, and carries its
own digest, ``manifest_sha256``: the SHA-256 of its canonical JSON (sorted keys, no spaces)
without that field, so a changed value anywhere in it is caught too. ``format_version`` and
``mvkp_jax`` ({"exported_with", "min", "below"}: the versions that read it) are the envelope
every format keeps: a reader checks them before anything else it would misread.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any

from absl import logging

import mvkp_jax
from mvkp_jax.errors import CheckpointError

FORMAT_VERSION = 1
READABLE_FORMATS = (1,)
TOOL = "mvkp_jax.pretrained"  # the manifest's "tool": a bundle this package wrote
MANIFEST_FILE = "model.json"
PARAMS_FILE = "params.msgpack"
DIGEST_KEY = "manifest_sha256"
# The scored splits whose figures a manifest carries, with their names in text.
SPLITS = {"test": "in-family test", "test_ood": "held-out styles",
          "test_appearance": "appearance shift"}
# The in-family test split scored against every pose that looks the same (``metrics.
# symmetric_pose_errors_deg``): the figure that means something for symmetric classes.
UP_TO_SYMMETRY = "test_up_to_symmetry"


class BundleError(CheckpointError):
    """A model bundle is missing, damaged, or needs another version of mvkp_jax."""


def parse_version(text: str) -> tuple[int, ...]:
    """"0.1.0" -> (0, 1, 0); the leading dotted integers only ("0.2.0.dev1" -> (0, 2, 0))."""
    match = re.match(r"\d+(\.\d+)*", str(text).strip())
    if match is None:
        raise ValueError(f"not a version: {text!r}")
    return tuple(int(part) for part in match.group(0).split("."))


def version_range(version: str | None = None) -> dict[str, str]:
    """The mvkp_jax versions a bundle exported by ``version`` (default: this one) declares it
    needs: that version up to the next minor release (a 0.x minor release may change the
    models)."""
    version = version or mvkp_jax.__version__
    parts = (*parse_version(version), 0, 0)[:3]
    return {"exported_with": version, "min": ".".join(map(str, parts)),
            "below": f"{parts[0]}.{parts[1] + 1}.0"}


def file_digest(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def manifest_digest(manifest: dict[str, Any]) -> str:
    """SHA-256 of the manifest's canonical JSON without ``DIGEST_KEY``."""
    body = {k: v for k, v in manifest.items() if k != DIGEST_KEY}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def seal(manifest: dict[str, Any]) -> dict[str, Any]:
    """The manifest with its ``DIGEST_KEY`` set."""
    body = {k: v for k, v in manifest.items() if k != DIGEST_KEY}
    return {**body, DIGEST_KEY: manifest_digest(body)}


def file_entries(folder: Path, names: list[str]) -> dict[str, dict[str, Any]]:
    """{name: {"bytes", "sha256"}} of files in ``folder``."""
    return {name: {"bytes": (folder / name).stat().st_size,
                   "sha256": file_digest(folder / name)} for name in sorted(names)}


def _format_problem(manifest: dict[str, Any], path: Path) -> str | None:
    fmt = manifest.get("format_version")
    if fmt in READABLE_FORMATS:
        return None
    need = manifest.get("mvkp_jax")
    need = (f"mvkp_jax >={need.get('min')},<{need.get('below')}" if isinstance(need, dict)
            else "another mvkp_jax")
    return (f"{path} is bundle format {fmt!r}, but the installed mvkp_jax "
            f"{mvkp_jax.__version__} reads format {', '.join(map(str, READABLE_FORMATS))}: "
            f"the model needs {need}")


def check_code_version(manifest: dict[str, Any], path: Path, installed: str | None = None
                       ) -> None:
    """Raise ``BundleError`` unless ``installed`` (default: this mvkp_jax's version) lies in
    the manifest's mvkp_jax range."""
    installed = installed or mvkp_jax.__version__
    need = manifest.get("mvkp_jax")
    try:
        low, below = parse_version(need["min"]), parse_version(need["below"])
    except (TypeError, KeyError, ValueError) as err:
        raise BundleError(f"{path} declares no readable mvkp_jax version range ({err!r})"
                          ) from err
    if not low <= parse_version(installed) < below:
        raise BundleError(f"{path}: the model needs mvkp_jax >={need['min']},<{need['below']} "
                          f"(it was exported with {need.get('exported_with')}); the installed "
                          f"mvkp_jax is {installed}: install a version in that range, or "
                          "re-export the model from its workdir with this one")


def read_manifest(folder: Path) -> dict[str, Any]:
    """The checked manifest of the bundle in ``folder``.

    Raises:
      BundleError: no manifest; one that is not JSON; a format this code does not read (said
        first: a newer format may seal itself otherwise); a digest that does not match;
        an mvkp_jax range that excludes the installed version.
    """
    path = folder / MANIFEST_FILE
    if not path.is_file():
        raise BundleError(f"{folder} is not a model bundle: it has no {MANIFEST_FILE}")
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise BundleError(f"{path} is damaged: not readable JSON ({err})") from err
    if not isinstance(manifest, dict):
        raise BundleError(f"{path} is damaged: it holds a {type(manifest).__name__}, not a "
                          "manifest")
    sealed = manifest.get(DIGEST_KEY) == manifest_digest(manifest)
    problem = _format_problem(manifest, path)
    if problem is not None:
        raise BundleError(problem + ("" if sealed else f" ({path} fails its checksum too: it "
                                     "may be damaged)"))
    if not sealed:
        raise BundleError(f"{path} fails its checksum ({DIGEST_KEY}): it changed since it was "
                          "exported; the bundle is damaged (export it again, or reinstall "
                          "the package for a shipped model)")
    check_code_version(manifest, path)
    return manifest


def verify_files(folder: Path, manifest: dict[str, Any]) -> None:
    """Raise ``BundleError`` naming the first listed file that is missing or whose size or
    SHA-256 differs from the manifest's; files it does not list are named in a warning."""
    files = manifest.get("files")
    if not isinstance(files, dict) or PARAMS_FILE not in files:
        raise BundleError(f"{folder / MANIFEST_FILE} lists no {PARAMS_FILE}")
    for name, entry in sorted(files.items()):
        path = folder / name
        if Path(name).name != name or not path.is_file():
            raise BundleError(f"{path} is missing from the bundle {folder}")
        if path.stat().st_size != entry.get("bytes") or file_digest(path) != entry.get(
                "sha256"):
            raise BundleError(f"{path} fails its checksum: it changed since the bundle was "
                              "exported; the bundle is damaged (export it again, or "
                              "reinstall the package for a shipped model)")
    extra = sorted(p.name for p in folder.iterdir() if p.name not in files
                   and p.name != MANIFEST_FILE)
    if extra:
        logging.warning("%s holds files its %s does not list, ignored: %s", folder,
                        MANIFEST_FILE, ", ".join(extra[:5]))
