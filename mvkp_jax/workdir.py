"""The workdir of one experiment: every path in it, and every read and write of its files.

Layout::

  <workdir>/config.json                      the resolved config (save_config / load_config)
  <workdir>/templates.npz                    the m template views (save_ / load_templates)
  <workdir>/metrics.jsonl, tensorboard/      training curves (``train.writer``)
  <workdir>/checkpoints/<stage>/<step>/      the last steps of a stage (``train.checkpoint``)
  <workdir>/checkpoints/<stage>_best/<step>/ its best step by the validation metric
  <workdir>/cache/                           the frozen-encoder feature cache
  <workdir>/data/<category>/                 the generated synthetic set (without data.root)
  <workdir>/data/renders/                    cached template and clean renders
  <workdir>/calibration.json                 the confidence's calibration
  <workdir>/report/                          report.json, report.md, <split>_predictions.npz,
                                             PNGs (``evaluation``)
  <workdir>/descriptor_report/               the stage-1 report (``descriptor_report``)

Every file is written atomically (``atomic``): a reader, or a run killed half-way, never
sees a partial one. Restoring a trained model is ``experiment.restore_model``; this module
sits below data/ and train/ (both read it), and a model needs both.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np

from mvkp_jax import atomic
from mvkp_jax.config_schema import check_complete, check_known_fields, default_schema
from mvkp_jax.errors import CheckpointError, ConfigError

PathLike = str | Path

CONFIG_FILE = "config.json"
TEMPLATES_FILE = "templates.npz"
METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"
CHECKPOINTS_DIR = "checkpoints"
CACHE_DIR = "cache"
DATA_DIR = "data"
CALIBRATION_FILE = "calibration.json"
REPORT_DIR = "report"
DESCRIPTOR_REPORT_DIR = "descriptor_report"
PREDICTIONS_FILE = "{split}_predictions.npz"
NPZ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile)  # what a bad .npz raises


# ----------------------------------------------------------------------------- paths


def config_path(workdir: PathLike) -> Path:
    return Path(workdir) / CONFIG_FILE


def templates_path(workdir: PathLike) -> Path:
    return Path(workdir) / TEMPLATES_FILE


def metrics_path(workdir: PathLike) -> Path:
    return Path(workdir) / METRICS_FILE


def tensorboard_dir(workdir: PathLike) -> Path:
    return Path(workdir) / TENSORBOARD_DIR


def checkpoints_dir(workdir: PathLike) -> Path:
    return Path(workdir) / CHECKPOINTS_DIR


def stage_dir(workdir: PathLike, stage: str, *, best: bool = False) -> Path:
    """``checkpoints/<stage>`` (or ``<stage>_best``): one Orbax step folder per checkpoint."""
    return checkpoints_dir(workdir) / (f"{stage}_best" if best else stage)


def cache_dir(workdir: PathLike) -> Path:
    return Path(workdir) / CACHE_DIR


def synthetic_dir(workdir: PathLike, category: str) -> Path:
    """Where a synthetic set is generated when the config gives no ``data.root``."""
    return Path(workdir) / DATA_DIR / category


def renders_dir(workdir: PathLike) -> Path:
    return Path(workdir) / DATA_DIR / "renders"


def calibration_path(workdir: PathLike) -> Path:
    return Path(workdir) / CALIBRATION_FILE


def report_dir(workdir: PathLike) -> Path:
    return Path(workdir) / REPORT_DIR


def descriptor_report_dir(workdir: PathLike) -> Path:
    return Path(workdir) / DESCRIPTOR_REPORT_DIR


def predictions_path(workdir: PathLike, split: str = "test") -> Path:
    return report_dir(workdir) / PREDICTIONS_FILE.format(split=split)


# ----------------------------------------------------------------------------- files


def load_npz(path: PathLike) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, read into memory (the file is closed)."""
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def save_config(config: ml_collections.ConfigDict, workdir: PathLike) -> Path:
    """Write the resolved config to ``<workdir>/config.json``."""
    return atomic.write_text(config_path(workdir),
                             config.to_json_best_effort(indent=2, sort_keys=True))


def read_stored_config(workdir: PathLike) -> dict[str, Any] | None:
    """The raw JSON of ``config.json``, or None when the workdir has none.

    Raises:
      ConfigError: the file is not JSON, or holds something other than an object.
    """
    path = config_path(workdir)
    if not path.exists():
        return None
    try:
        stored = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path} is not valid JSON ({err})") from err
    if not isinstance(stored, dict):
        raise ConfigError(f"{path} holds a {type(stored).__name__}, not a config")
    return stored


def load_config(workdir: PathLike) -> ml_collections.ConfigDict:
    """The resolved config of a workdir (``config.json``).

    Raises:
      FileNotFoundError: no config.json. ConfigError: not JSON, fields the code does not
        know (``config_schema.default_schema``), or fields it needs missing
        (``config_schema.check_complete``).
    """
    stored = read_stored_config(workdir)
    if stored is None:
        raise FileNotFoundError(f"{config_path(workdir)} not found: not a workdir written by "
                                "experiments.train")
    schema = default_schema()
    if schema is not None:
        check_known_fields(stored, schema.to_dict(), source=str(config_path(workdir)))
        check_complete(stored, schema.to_dict(), source=str(config_path(workdir)))
    return ml_collections.ConfigDict(stored)


# The arrays of templates.npz that a trained model reads, with their number of dimensions.
TEMPLATE_ARRAYS = {"image": 4, "keypoints": 3, "angles": 2}


def check_templates(arrays: Mapping[str, np.ndarray], path: PathLike) -> None:
    """Raise ``CheckpointError`` naming ``path`` and the array when the template views lack
    one of ``TEMPLATE_ARRAYS`` or hold one of another rank or number of views."""
    missing = sorted(set(TEMPLATE_ARRAYS) - set(arrays))
    if missing:
        raise CheckpointError(f"{path} lacks {missing} (it holds {sorted(arrays)}): it is "
                              "damaged; delete it and re-run experiments.train on this workdir, "
                              "which renders the template views again")
    views = {name: np.shape(arrays[name]) for name in TEMPLATE_ARRAYS}
    for name, ndim in TEMPLATE_ARRAYS.items():
        if len(views[name]) != ndim or views[name][0] != views["image"][0]:
            raise CheckpointError(f"{path}: {name} has shape {views[name]}, not {ndim} "
                                  f"dimensions over the {views['image'][:1]} views of image: "
                                  "it is damaged; delete it and re-run experiments.train on "
                                  "this workdir, which renders the template views again")


def load_templates(workdir: PathLike) -> dict[str, np.ndarray]:
    """The template views a workdir was trained with: image (m, H, W, 3), keypoints
    (m, N, 2), keypoint_visible (m, N), angles (m, 3) degrees, ... (``templates.npz``).

    Raises:
      FileNotFoundError: no templates.npz. CheckpointError: unreadable, or damaged
        (``check_templates``).
    """
    path = templates_path(workdir)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: it is written when stage 2 starts; "
                                "was this workdir trained with experiments.train?")
    try:
        arrays = load_npz(path)
    except NPZ_ERRORS as err:
        raise CheckpointError(f"{path} is unreadable ({err})") from err
    check_templates(arrays, path)
    return arrays


def save_templates(workdir: PathLike, arrays: Mapping[str, np.ndarray]) -> Path:
    return atomic.save_npz(templates_path(workdir), arrays)


def save_predictions(workdir: PathLike, split: str, **arrays: np.ndarray) -> Path:
    """``<workdir>/report/<split>_predictions.npz``: per-image arrays of one split."""
    return atomic.save_npz(predictions_path(workdir, split), arrays)


def load_predictions(workdir: PathLike, split: str = "test") -> dict[str, np.ndarray]:
    """Per-image arrays written by evaluation: predicted / true (B, 3) degrees, error_deg
    (B,), confidence (B,) (calibrated; see ``calibration``) and, in reports written since
    calibration exists, raw_confidence (B,)."""
    path = predictions_path(workdir, split)
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run python -m experiments.evaluate "
                                f"--workdir={workdir} first")
    return load_npz(path)


def write_report(workdir: PathLike, report: Mapping[str, Any], markdown: str) -> Path:
    """``report/report.json`` and ``report/report.md``; returns the folder."""
    out = report_dir(workdir)
    atomic.write_json(out / "report.json", dict(report), indent=2)
    atomic.write_text(out / "report.md", markdown)
    return out


SHARED_STAGES_FILE = "shared_stages.json"


def shared_stages(workdir: PathLike) -> dict[str, str]:
    """{stage: source workdir} of the stages ``copy_stage`` copied into ``workdir``."""
    path = Path(workdir) / SHARED_STAGES_FILE
    if not path.exists():
        return {}
    try:
        shared = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path} is unreadable ({err})") from err
    if not isinstance(shared, dict):
        raise ConfigError(f"{path} holds a {type(shared).__name__}, not {{stage: source}}")
    return {str(k): str(v) for k, v in shared.items()}


def copy_stage(source: PathLike, target: PathLike, stage: str) -> Path:
    """Copy ``source``'s checkpoints of ``stage`` into ``target`` (which must lack them), so
    a run in ``target`` resumes from them (e.g. a shared stage 1). ``target`` records the
    copy in ``shared_stages.json``: the copied checkpoints hold ``source``'s config, so the
    resume check of a workdir without config.json does not read them as its own."""
    copied = Path(shutil.copytree(stage_dir(source, stage), stage_dir(target, stage)))
    shared = {**shared_stages(target), stage: str(Path(source).resolve())}
    atomic.write_json(Path(target) / SHARED_STAGES_FILE, shared, indent=2)
    return copied
