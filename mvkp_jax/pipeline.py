"""The main job: data, stage 1 (descriptors), stage 2 (pose) or the baseline, evaluation.

``train_and_evaluate(config, workdir)`` is what ``python -m experiments.train`` runs. The
stages are ``mvkp_jax.stages`` specs; every stage resumes from its own checkpoints, so
re-running an interrupted command continues it; a finished stage is skipped (its final
checkpoint is restored).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import jax
import ml_collections

from mvkp_jax.data.batch import SUPERVISIONS  # noqa: F401 - SUPERVISIONS: CLI
from mvkp_jax import provenance
from mvkp_jax.data.sources import ExperimentData, prepare_data, synthetic_root
from mvkp_jax.errors import ConfigError
from mvkp_jax.stages import (
    train_baseline_stage,
    train_descriptor_stage,
    train_pose_stage,
)
from mvkp_jax.train import sharding
from mvkp_jax.train.config_checks import check_resume, validate_config
from mvkp_jax.workdir import save_config, templates_path
from mvkp_jax.workdir_lock import WorkdirLock


def check_workdir(workdir: Path, *, min_free_bytes: int = 200 * 2**20) -> None:
    """Fail before training when the workdir cannot be written or its disk is nearly full."""
    import shutil
    import tempfile

    try:
        workdir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=workdir):
            pass
    except OSError as err:
        raise OSError(f"workdir {workdir} is not writable ({err.strerror})") from err
    free = shutil.disk_usage(workdir).free
    if free < min_free_bytes:
        raise OSError(f"only {free / 2**20:.0f} MiB free under {workdir}; checkpoints and data "
                      f"need at least {min_free_bytes / 2**20:.0f} MiB")


def _prepare_data_once(config, workdir: Path) -> ExperimentData:
    """Process 0 generates and caches the data; the others wait, then load the caches."""
    if jax.process_count() == 1:
        return prepare_data(config, workdir)
    from jax.experimental import multihost_utils

    data = prepare_data(config, workdir) if sharding.is_primary() else None
    multihost_utils.sync_global_devices("mvkp_jax: data prepared")
    return data if data is not None else prepare_data(config, workdir)


def _record_environment(config, workdir: Path) -> None:
    """``provenance.record_run``: this machine and software, and fingerprints of the synthetic
    set and the template renders, appended to ``<workdir>/environment.json``."""
    data = None
    if config.data.source == "synthetic":
        data = provenance.synthetic_set_fingerprint(synthetic_root(config, workdir))
    provenance.record_run(workdir, data=data, templates=templates_path(workdir))


STAGE_CHOICES = ("all", "descriptor")


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str | Path, *,
                       evaluate: bool = True, stages: str = "all") -> dict[str, Any]:
    """Run the experiment of ``config`` in ``workdir``; returns the evaluation report.

    ``stages="descriptor"`` trains (or resumes) stage 1 only and returns its descriptor
    report (``descriptor_report``); a later ``stages="all"`` run in the same workdir reuses
    that stage-1 checkpoint. In a multi-process run every process trains; only process 0
    writes the config, logs and the report (checkpoints are written jointly by Orbax).

    Before anything is written the config is validated (``config_checks``), the workdir is
    locked against a second run (``workdir_lock``) and, when it holds a config.json, the
    config must be one that may resume it (``config_checks.check_resume``).
    """
    if stages not in STAGE_CHOICES:
        raise ConfigError(f"stages must be one of {STAGE_CHOICES}; got {stages!r}")
    validate_config(config, stages=stages)
    workdir = Path(workdir).resolve()
    check_workdir(workdir)
    lock = WorkdirLock(workdir) if sharding.is_primary() else contextlib.nullcontext()
    with lock:
        check_resume(config, workdir)
        if sharding.is_primary():
            save_config(config, workdir)
        return _train_and_evaluate(config, workdir, evaluate=evaluate, stages=stages)


def _train_and_evaluate(config, workdir: Path, *, evaluate: bool, stages: str):
    writer = sharding.make_writer(workdir, tensorboard=bool(config.tensorboard))
    try:
        data = _prepare_data_once(config, workdir)
        if sharding.is_primary():
            _record_environment(config, workdir)
        if config.method == "baseline":
            train_baseline_stage(config, workdir, data, writer)
        else:
            graphdef, state = train_descriptor_stage(config, workdir, data, writer)
            if stages == "all":
                train_pose_stage(config, workdir, data, writer, graphdef, state)
    finally:
        writer.close()
    if not evaluate or not sharding.is_primary():
        return {}
    if stages == "descriptor":
        from mvkp_jax import descriptor_report
        return descriptor_report.evaluate_descriptor_workdir(config, workdir, data, graphdef,
                                                             state)
    from mvkp_jax import evaluation
    return evaluation.evaluate_workdir(workdir, data=data)
