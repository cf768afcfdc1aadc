"""Metric writers: JSONL in the workdir (always), TensorBoard via tensorboardX (optional).

The interface follows CLU's metric writers (scalars, images, hparams) without the dependency.
Only process 0 writes in multi-host runs; other processes get a ``NullWriter``.

A resumed stage appends a resume row (``mark_resume``: ``{"step", "stage", "resumed_from"}``)
before it logs again: the rows a killed run had logged after its last checkpoint are then
superseded, and ``read_metrics`` drops them (the file itself is only ever appended to).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from absl import logging

from mvkp_jax import atomic
from mvkp_jax import workdir as wd

RESUMED = "resumed_from"  # the key of a resume row


def _py(value: Any) -> Any:
    arr = np.asarray(value)
    if arr.ndim == 0:
        v = arr.item()
        return None if isinstance(v, float) and not math.isfinite(v) else v
    return arr.tolist()


class MetricWriter:
    """Appends ``{"step", "stage", "time", **scalars}`` lines to ``<workdir>/metrics.jsonl``."""

    def __init__(self, workdir: str | Path, *, tensorboard: bool = False):
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._jsonl = open(wd.metrics_path(self.workdir), "a", buffering=1)
        self._tb = None
        if tensorboard:
            try:
                from tensorboardX import SummaryWriter
            except ImportError as err:
                raise ImportError("tensorboard=True needs tensorboardX: "
                                  "pip install 'mvkp_jax[tensorboard]'") from err
            self._tb = SummaryWriter(str(wd.tensorboard_dir(self.workdir)))

    def _append(self, record: Mapping[str, Any]) -> None:
        with atomic.naming(wd.metrics_path(self.workdir)):  # a full disk names the file
            self._jsonl.write(json.dumps(record) + "\n")

    def write_scalars(self, step: int, scalars: Mapping[str, Any], *, stage: str = "") -> None:
        record = {"step": int(step), "stage": stage, "time": time.time()}
        record.update({k: _py(v) for k, v in scalars.items()})
        self._append(record)
        if self._tb is not None:
            for k, v in scalars.items():
                if np.ndim(v) == 0:
                    self._tb.add_scalar(f"{stage}/{k}" if stage else k, float(v), int(step))

    def mark_resume(self, step: int, *, stage: str) -> None:
        """Record that ``stage`` resumed from its checkpoint at ``step``: its rows of later
        steps logged before this one are superseded (``read_metrics``)."""
        self._append({"step": int(step), "stage": stage, "time": time.time(), RESUMED: int(step)})
        self.flush()

    def flush(self) -> None:
        with atomic.naming(wd.metrics_path(self.workdir)):
            self._jsonl.flush()
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        self._jsonl.close()
        if self._tb is not None:
            self._tb.close()


class NullWriter(MetricWriter):
    """Writes nothing (non-zero processes)."""

    def __init__(self, *args, **kwargs):  # noqa: D107 - nothing to set up
        pass

    def write_scalars(self, step, scalars, *, stage=""):
        pass

    def mark_resume(self, step, *, stage):
        pass

    def flush(self):
        pass

    def close(self):
        pass


def _kind(record: Mapping[str, Any]) -> str:
    """"eval" for a validation row (``val_*`` keys), else "train"."""
    return "eval" if any(k.startswith("val_") for k in record) else "train"


def _current(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``records`` without the superseded rows: those of a stage at steps after a later
    resume row's step, and all but the last row of each (stage, step, kind) (files written
    before resume rows), in file order."""
    kept: list[dict[str, Any] | None] = []
    for rec in records:
        if RESUMED in rec:
            stage, step = rec.get("stage"), int(rec[RESUMED])
            kept = [r if r is None or r.get("stage") != stage or int(r.get("step", 0)) <= step
                    else None for r in kept]
            continue
        kept.append(rec)
    last = {}
    for i, rec in enumerate(kept):
        if rec is not None:
            last[(rec.get("stage"), rec.get("step"), _kind(rec))] = i
    return [kept[i] for i in sorted(last.values())]


def read_metrics(workdir: str | Path, stage: str | None = None) -> list[dict[str, Any]]:
    """The JSONL records of a workdir (optionally of one stage), in order, without the rows
    a resumed run superseded (module docstring): one row per (stage, step, kind)."""
    path = wd.metrics_path(workdir)
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            logging.warning("skipping a truncated line in %s", path)  # a kill mid-write
            continue
        if isinstance(rec, dict):
            records.append(rec)
    return [r for r in _current(records) if stage is None or r.get("stage") == stage]
