"""Checks of an experiment config before any work: its values, its field names, and whether
it may resume a workdir made with another (stored) config.

A resumed run may change only ``RESUMABLE_FIELDS`` (how often it logs, evaluates and
checkpoints), may set a field its stored config predates to the value the code reads in its
absence (``config_schema.LEGACY_DEFAULTS``), and may extend ``GROWABLE_FIELDS`` (the step
counts; a larger count continues the run, with the learning-rate schedule stretched to the
new length from the resumed step on). Stage 1 may only grow while stage 2 has not started,
since stage 2 starts from stage 1's final encoder. Every other difference needs a new
workdir.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import ml_collections

from mvkp_jax import workdir as wd
from mvkp_jax.config_schema import (  # noqa: F401 - re-exported: the checks' one import
    LEGACY_DEFAULTS,
    OPEN_SECTIONS,
    as_json,
    check_known_fields,
    default_schema,
    flatten,
    legacy_value,
)
from mvkp_jax.errors import ConfigError
from mvkp_jax.model_config import finetune_encoder_from

METHODS = ("method", "baseline")
REGIMES = ("N", "D")
ENCODER_STRIDE_MULTIPLE = 16  # the encoder's pooling chain needs image_size % 16 == 0

RESUMABLE_FIELDS = ("progress", "log_every", "tensorboard", "checkpoint.every",
                    "checkpoint.keep", "descriptor.eval_every", "pose.eval_every")
GROWABLE_FIELDS = ("descriptor.steps", "pose.steps")


def _int(config, path: str, minimum: int, why: str = "") -> str | None:
    value = config
    for key in path.split("."):
        value = value[key]
    if isinstance(value, bool) or not isinstance(value, int):
        return f"{path} must be an integer; got {value!r}"
    if value < minimum:
        return f"{path} must be >= {minimum}{why}; got {value}"
    return None


def validate_config(config: ml_collections.ConfigDict, *, stages: str = "all") -> None:
    """Raise ``ConfigError`` naming every invalid value, before data or training starts."""
    problems = [_int(config, path, minimum) for path, minimum in [
        ("descriptor.steps", 1), ("pose.steps", 1), ("descriptor.batch_size", 1),
        ("pose.batch_size", 1), ("data.image_size", 1),
        ("model.num_views", 1), ("log_every", 1), ("checkpoint.every", 1),
        ("checkpoint.keep", 1), ("descriptor.eval_every", 0), ("pose.eval_every", 0),
        ("data.num_template_renders", 1)]]
    if "num_pose_labels" in config.data:
        problems.append(_int(config, "data.num_pose_labels", 0, " (0: every pose label)"))
    gap = config.descriptor.get("pair_max_azimuth_gap", 180.0)
    if isinstance(gap, bool) or not isinstance(gap, int | float) or not gap > 0:
        problems.append(f"descriptor.pair_max_azimuth_gap must be a number of degrees > 0 "
                        f"(180: any render); got {gap!r}")
    flip = legacy_value(config, "data.augment.flip_prob")
    if isinstance(flip, bool) or not isinstance(flip, int | float) or not 0 <= flip <= 1:
        problems.append(f"data.augment.flip_prob must be a probability in [0, 1]; got {flip!r}")
    try:
        finetune_encoder_from(config)
    except ConfigError as err:
        problems.append(str(err))
    if config.data.source == "synthetic":
        problems += [_int(config, f"data.num_{split}", 1) for split in ("train", "val", "test")]
    size = config.data.image_size
    if isinstance(size, int) and size > 0 and size % ENCODER_STRIDE_MULTIPLE:
        problems.append(f"data.image_size must be a multiple of {ENCODER_STRIDE_MULTIPLE} "
                        f"(the encoder's stride); got {size}")
    if config.method not in METHODS:
        problems.append(f"method must be one of {METHODS}; got {config.method!r}")
    if config.data.regime not in REGIMES:
        problems.append(f"data.regime must be one of {REGIMES}; got {config.data.regime!r}")
    for section in ("descriptor", "pose"):
        lr = config[section].learning_rate
        if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not lr > 0:
            problems.append(f"{section}.learning_rate must be a number > 0; got {lr!r}")
    if stages == "descriptor" and config.method != "method":
        problems.append("stages='descriptor' needs method='method' (the baseline has no "
                        "descriptor stage)")
    problems = [p for p in problems if p]
    if not problems and config.method == "method":
        # The pose model's own checks (part dropout, layout jitter, views against bins), so
        # that a bad stage-2 value stops the run before stage 1 trains, not after it.
        from mvkp_jax.model_config import pose_model_config  # here: it imports the models
        try:
            pose_model_config(config)
        except (ValueError, TypeError) as err:
            problems.append(f"model.pose: {err}")
    if problems:
        raise ConfigError("invalid config: " + "; ".join(problems))


def _describe(path: str, old: Any, new: Any) -> str:
    return f"{path}: {old!r} -> {new!r}"


def resume_differences(stored: Mapping[str, Any], config: ml_collections.ConfigDict, *,
                       workdir: Path) -> list[str]:
    """The differences of ``config`` from a workdir's stored config that forbid resuming."""
    # Open sections key by key, so that a key added to one (a LEGACY_DEFAULTS path) resumes.
    old, new = flatten(as_json(stored), whole=()), flatten(as_json(config), whole=())
    missing = object()
    differences = []
    for path in sorted(set(old) | set(new)):
        a, b = old.get(path, missing), new.get(path, missing)
        if a == b or path in RESUMABLE_FIELDS:
            continue
        if a is missing and path in LEGACY_DEFAULTS and b == LEGACY_DEFAULTS[path]:
            continue
        if path in GROWABLE_FIELDS and isinstance(a, int) and isinstance(b, int) and b > a:
            pose_started = wd.stage_dir(workdir, "pose").exists()
            if path == "descriptor.steps" and pose_started and new.get("method") == "method":
                differences.append(_describe(path, a, b) + " (stage 2 has started from the "
                                   "old stage 1)")
            continue
        differences.append(_describe(path, "<absent>" if a is missing else a,
                                     "<absent>" if b is missing else b))
    return differences


def check_resume(config: ml_collections.ConfigDict, workdir: Path) -> None:
    """Raise ``ConfigError`` when ``workdir`` holds a config.json that ``config`` may not
    resume (module docstring); nothing is written either way."""
    path = wd.config_path(workdir)
    if not path.exists():
        return
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path} is unreadable ({err}): use a new workdir") from err
    differences = resume_differences(stored, config, workdir=workdir)
    if differences:
        raise ConfigError(
            f"{workdir} was made with another config ({'; '.join(differences)}): use a new "
            f"workdir (a resumed run may only change {', '.join(RESUMABLE_FIELDS)} and "
            f"increase {', '.join(GROWABLE_FIELDS)})")
