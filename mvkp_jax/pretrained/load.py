"""Load a model bundle (a shipped one by name, or any by path: ``find.resolve``), verified
first. Loading checks the manifest (its own checksum, format and mvkp_jax range:
``manifest.read_manifest``) and every file's checksum before it reads any array, builds the
model from the manifest's config and restores the parameters only.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np
from flax import nnx

from mvkp_jax import workdir as wd
from mvkp_jax.calibration import PlattCalibration
from mvkp_jax.config_schema import check_complete, check_known_fields, default_schema
from mvkp_jax.experiment import build_model, model_stage
from mvkp_jax.pretrained import manifest as mf
from mvkp_jax.pretrained import params as params_file
from mvkp_jax.pretrained.find import verified_manifest

# Left out of ``provenance`` (the config is there as ``estimator.config``).
_NOT_PROVENANCE = ("config", mf.DIGEST_KEY)


def config_of(manifest: dict[str, Any], path: Path) -> ml_collections.ConfigDict:
    """The manifest's config, checked as ``workdir.load_config`` checks a workdir's."""
    stored = manifest.get("config")
    if not isinstance(stored, dict):
        raise mf.BundleError(f"{path} holds no config")
    schema = default_schema()
    source = f"{path} (config)"
    if schema is not None:
        check_known_fields(stored, schema.to_dict(), source=source)
        check_complete(stored, schema.to_dict(), source=source)
    return ml_collections.ConfigDict(stored)


@dataclasses.dataclass
class Bundle:
    """A verified, loaded bundle: ``model`` in eval mode, ``templates`` (the method) and
    ``calibration`` as ``PoseEstimator`` takes them."""

    path: Path
    manifest: dict[str, Any]
    config: ml_collections.ConfigDict
    model: nnx.Module
    templates: dict[str, np.ndarray] | None
    calibration: PlattCalibration | None

    @property
    def provenance(self) -> dict[str, Any]:
        """The manifest without the config: name, category, commit, seeds, figures, sizes."""
        return {"bundle": str(self.path), **{k: v for k, v in self.manifest.items()
                                             if k not in _NOT_PROVENANCE}}


def load(name_or_path: str | os.PathLike) -> Bundle:
    """Verify and load a bundle (module docstring).

    Raises:
      BundleError: not found, damaged, another format or mvkp_jax range, or parameters that
        do not fit the config's model. ConfigError: a config this code does not know.
    """
    folder, manifest = verified_manifest(name_or_path)
    path = folder / mf.MANIFEST_FILE
    config = config_of(manifest, path)
    stage = model_stage(config, folder)
    abstract = nnx.eval_shape(lambda: build_model(config, stage, rngs=nnx.Rngs(0)))
    model = params_file.restore(folder / mf.PARAMS_FILE, abstract)
    templates = (wd.load_templates(folder) if wd.TEMPLATES_FILE in manifest["files"]
                 else None)
    try:
        calibration = PlattCalibration.load(folder)
    except ValueError as err:
        raise mf.BundleError(str(err)) from err
    return Bundle(folder, manifest, config, model, templates, calibration)
