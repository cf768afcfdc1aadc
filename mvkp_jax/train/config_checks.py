"""Checks of an experiment config before any work: its values, its field names, and whether
it may resume a workdir made with another (stored) config.

A resumed run may change only ``RESUMABLE_FIELDS`` (how often it logs, evaluates and
checkpoints), may set a field its stored config predates to the value the code reads in its
absence (``config_schema.LEGACY_DEFAULTS``), and may extend ``GROWABLE_FIELDS`` (the step
counts; a larger count continues the run, with the learning-rate schedule stretched to the
new length from the resumed step on). Stage 1 may only grow while stage 2 has not started,
since stage 2 starts from stage 1's final encoder. Every other difference needs a new
workdir. A workdir whose config.json is gone is checked against the resolved config its
newest checkpoint stores.

``validate_config`` checks every value before any data is made: numbers, every enumerated
field (``enumerated_fields``) and every component chosen by name or import path
(``component_checks``).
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


def enumerated_fields() -> dict[str, tuple[str, ...]]:
    """Every config field that takes one of a fixed set of strings, and that set. (Losses,
    optimisers and schedules, which also take import paths, are ``component_checks``'.)"""
    from mvkp_jax.correspondence import VARIANTS
    from mvkp_jax.data.batch import SUPERVISIONS
    from mvkp_jax.data.real import SOURCES
    from mvkp_jax.decoding import DECODE_METHODS
    from mvkp_jax.train.feature_cache import DTYPES

    return {"method": METHODS, "data.source": ("synthetic", *sorted(SOURCES)),
            "data.regime": REGIMES, "model.correspondence.variant": VARIANTS,
            "descriptor.supervision": SUPERVISIONS, "pose.decode": DECODE_METHODS,
            "pose.feature_cache_dtype": tuple(DTYPES)}


def enum_problems(config: ml_collections.ConfigDict) -> list[str]:
    """One message per enumerated field (``enumerated_fields``) whose value is not valid, and
    for a ``category`` with no keypoint schema (built in or registered)."""
    from mvkp_jax.keypoints import get_schema

    problems = []
    try:
        get_schema(str(config.category))
    except ValueError as err:
        problems.append(f"category: {err}")
    for path, valid in enumerated_fields().items():
        node = config
        for key in path.split("."):
            node = node.get(key) if hasattr(node, "get") else None
        if node not in valid:
            problems.append(f"{path} must be one of {valid}; got {node!r}")
    return problems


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
    problems += enum_problems(config)
    for section in ("descriptor", "pose"):
        lr = config[section].learning_rate
        if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not lr > 0:
            problems.append(f"{section}.learning_rate must be a number > 0; got {lr!r}")
    if stages == "descriptor" and config.method != "method":
        problems.append("stages='descriptor' needs method='method' (the baseline has no "
                        "descriptor stage)")
    problems = [p for p in problems if p]
    if not problems:  # components by name or import path, tried on tiny inputs
        from mvkp_jax.train.component_checks import component_problems
        problems += component_problems(config)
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


def _checkpoint_config(workdir: Path) -> tuple[dict[str, Any], str] | None:
    """The config stored in the workdir's newest checkpoint and where (None: no checkpoint).
    Stages copied in by ``workdir.copy_stage`` are left out: they hold their source's config.

    Raises ``ConfigError`` when checkpoints exist but record no config."""
    from mvkp_jax.train.checkpoint import newest_config
    from mvkp_jax.train.experiment_state import STAGES

    own = tuple(s for s in STAGES if s not in wd.shared_stages(workdir))
    found = newest_config(workdir, own)
    if found is None:
        return None
    stored, where = found
    if stored is None:
        raise ConfigError(f"{wd.config_path(workdir)} is missing and the checkpoints (newest "
                          f"{where}) record no config: restore config.json or use a new "
                          "workdir")
    return stored, f"the config stored in checkpoint {where} ({wd.CONFIG_FILE} is missing)"


def stored_config(workdir: Path) -> tuple[dict[str, Any], str] | None:
    """(the config a workdir was made with, where it was read), or None for a new workdir.

    It is config.json; when that is gone but checkpoints exist, the resolved config stored
    in the newest checkpoint (every checkpoint's meta holds it), so that deleting
    config.json does not turn off the resume check."""
    path = wd.config_path(workdir)
    if not path.exists():
        return _checkpoint_config(workdir)
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path} is unreadable ({err}): use a new workdir") from err
    if not isinstance(stored, dict):
        raise ConfigError(f"{path} holds a {type(stored).__name__}, not a config: use a new "
                          "workdir")
    return stored, str(path)


def check_resume(config: ml_collections.ConfigDict, workdir: Path) -> None:
    """Raise ``ConfigError`` when ``workdir`` was made with a config (``stored_config``:
    config.json, or its newest checkpoint's when config.json is gone) that ``config`` may
    not resume (module docstring); nothing is written either way. A run that may resume
    a workdir without config.json writes it again (``pipeline``)."""
    found = stored_config(workdir)
    if found is None:
        return
    stored, source = found
    differences = resume_differences(stored, config, workdir=workdir)
    if differences:
        via = "" if source == str(wd.config_path(workdir)) else f" (read from {source})"
        raise ConfigError(
            f"{workdir} was made with another config ({'; '.join(differences)}){via}: use a "
            f"new workdir (a resumed run may only change {', '.join(RESUMABLE_FIELDS)} and "
            f"increase {', '.join(GROWABLE_FIELDS)})")
