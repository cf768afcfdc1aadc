"""Export a trained, evaluated workdir as a model bundle (``mvkp_jax.pretrained``'s layout).

The bundle gets the finished model's parameters and batch statistics (``params``; no
optimiser state), the template views (the method), the confidence calibration, and
``model.json``: the config, the provenance (training commit, seed, wall time), the figures
of the workdir's evaluation report and the OOD threshold, computed here from the workdir's
validation images (a bundle has none). The bundle is written in a temporary folder beside
``out`` and renamed into place; an existing ``out`` is replaced only when it is a bundle
this tool wrote (``overwrite``), and any other non-empty folder is refused.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from mvkp_jax import provenance
from mvkp_jax import workdir as wd
from mvkp_jax.errors import DirectoryNotOwnedError
from mvkp_jax.inference import OOD_QUANTILE, OOD_REFERENCE_IMAGES, PoseEstimator
from mvkp_jax.pretrained import manifest as mf
from mvkp_jax.pretrained import params as params_file

def _split_figures(metrics: dict[str, Any]) -> dict[str, Any]:
    ci = metrics.get("ci95") or {}
    return {"acc_pi_6": metrics["acc_pi_6"], "acc_pi_6_ci95": ci.get("acc_pi_6"),
            "med_err": metrics["med_err"], "med_err_ci95": ci.get("med_err"),
            "n": metrics["n"], "n_instances": metrics.get("n_instances"),
            "interval": f"95% bootstrap over {metrics.get('ci95_resampled', 'images')}"}


def _all_finite(value: Any) -> bool:
    """No NaN or infinity anywhere in a nest of dicts, lists and numbers."""
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(_all_finite(v) for v in value)
    return not isinstance(value, float) or math.isfinite(value)


def figures(workdir: Path, category: str) -> dict[str, Any]:
    """The evaluation report's scores: {"seeds": 1, "test", "test_ood", "test_appearance",
    "test_up_to_symmetry" (those the report has): {acc_pi_6, acc_pi_6_ci95, med_err,
    med_err_ci95, n, n_instances, interval}, "confidence_ece"}; "test_up_to_symmetry" adds
    the fraction of test images whose model has a symmetry about its up axis.

    Raises:
      FileNotFoundError: no report (the workdir was not evaluated).
    """
    path = wd.report_dir(workdir) / "report.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: a bundle ships its figures; run python -m "
                                f"experiments.evaluate --workdir={workdir} first")
    report = json.loads(path.read_text())
    if report.get("split") != "test" or category not in report.get("per_class", {}):
        raise ValueError(f"{path} is not a test-split report of {category}")
    out: dict[str, Any] = {"seeds": 1, "test": _split_figures(report["per_class"][category])}
    for split, metrics in (report.get("shifted_splits") or {}).items():
        if split in mf.SPLITS and isinstance(metrics, dict) and "acc_pi_6" in metrics:
            out[split] = _split_figures(metrics)
    sym = report.get("symmetry_aware")
    if isinstance(sym, dict) and "acc_pi_6" in sym:  # against every look-alike pose
        entry = dict(_split_figures(sym), symmetric_fraction=sym.get("symmetric_fraction"))
        if _all_finite(entry):  # a tiny split may leave an interval undefined (NaN)
            out[mf.UP_TO_SYMMETRY] = entry
    out["confidence_ece"] = (report.get("confidence") or {}).get("ece")
    return out


def _timestamp(iso: str) -> float:
    return datetime.datetime.fromisoformat(iso).timestamp()


def training_time(workdir: Path) -> dict[str, Any]:
    """{"wall_time_s", "runs", "started", "finished"}: the sum over the runs in the workdir
    (``environment.json``'s starts) of the time from a run's start to its last
    ``metrics.jsonl`` record, so the pauses between resumed runs do not count. Without
    ``environment.json``, the first to the last record. None where nothing is recorded."""
    times = []
    if wd.metrics_path(workdir).exists():
        for line in wd.metrics_path(workdir).read_text().splitlines():
            try:
                times.append(float(json.loads(line)["time"]))
            except (ValueError, KeyError, TypeError):
                continue  # a torn last line of a killed run
    starts = sorted(_timestamp(r["started"]) for r in provenance.read_runs(workdir)
                    if "started" in r)
    if not times:
        return {"wall_time_s": None, "runs": len(starts), "started": None, "finished": None}
    times.sort()
    if not starts:
        starts = [times[0]]
    total = 0.0
    for i, start in enumerate(starts):
        end = starts[i + 1] if i + 1 < len(starts) else float("inf")
        inside = [t for t in times if start <= t < end]
        if inside:
            total += inside[-1] - start

    def iso(t: float) -> str:
        return datetime.datetime.fromtimestamp(t, datetime.timezone.utc).isoformat(
            timespec="seconds")

    return {"wall_time_s": round(total, 1), "runs": len(starts), "started": iso(starts[0]),
            "finished": iso(times[-1])}


def training_source(workdir: Path) -> dict[str, Any] | None:
    """The git commit (and whether the checkout was modified) of the workdir's last run."""
    runs = provenance.read_runs(workdir)
    return (runs[-1].get("environment") or {}).get("source") if runs else None


def _owned_bundle(folder: Path) -> bool:
    """Whether ``folder`` holds a bundle this tool wrote and nothing else."""
    try:
        manifest = json.loads((folder / mf.MANIFEST_FILE).read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(manifest, dict) or manifest.get("tool") != mf.TOOL:
        return False
    listed = set(manifest.get("files") or {}) | {mf.MANIFEST_FILE}
    return all(p.is_file() and p.name in listed for p in folder.iterdir())


def check_out(out: Path, overwrite: bool) -> bool:
    """Whether ``out`` holds a bundle to replace (False: it is absent or an empty folder).

    Raises:
      DirectoryNotOwnedError: ``out`` is a file, or a non-empty folder that is not a bundle
        this tool wrote (or holds other files too).
      FileExistsError: ``out`` is such a bundle and ``overwrite`` is False.
    """
    if not out.exists() and not out.is_symlink():
        return False
    if out.is_symlink() or not out.is_dir():
        raise DirectoryNotOwnedError(f"{out} exists and is not a folder: nothing written")
    if not any(out.iterdir()):
        return False
    if not _owned_bundle(out):
        raise DirectoryNotOwnedError(f"{out} is not empty and is not a model bundle this tool "
                                     "wrote (or holds other files too): nothing written; "
                                     "choose another --out")
    if not overwrite:
        raise FileExistsError(f"{out} holds a model bundle already: pass --overwrite to "
                              "replace it")
    return True


def _write(folder: Path, workdir: Path, estimator: PoseEstimator, name: str
           ) -> dict[str, Any]:
    """Write the bundle's files into ``folder``; returns the sealed manifest."""
    config = estimator.config
    params_file.save(folder / mf.PARAMS_FILE, estimator.model)
    names = [mf.PARAMS_FILE]
    if estimator.method == "method":
        shutil.copyfile(wd.templates_path(workdir), folder / wd.TEMPLATES_FILE)
        names.append(wd.TEMPLATES_FILE)
    shutil.copyfile(wd.calibration_path(workdir), folder / wd.CALIBRATION_FILE)
    names.append(wd.CALIBRATION_FILE)
    files = mf.file_entries(folder, names)
    manifest = {
        "tool": mf.TOOL, "format_version": mf.FORMAT_VERSION, "mvkp_jax": mf.version_range(),
        "name": name, "category": str(config.category), "method": estimator.method,
        "config_name": str(config.name), "seed": int(config.seed),
        # The synthetic set, its splits and the template renders are drawn from config.seed.
        "data_seed": int(config.seed),
        "image_size": estimator.image_size, "test_time_flip": estimator.test_time_flip,
        "checkpoint": dict(estimator.checkpoint),
        "source": training_source(workdir),
        "exported": {"at": datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec="seconds"), "from_workdir": str(workdir)},
        "training": training_time(workdir),
        "figures": figures(workdir, str(config.category)),
        "ood": {"threshold": estimator.ood_threshold, "quantile": OOD_QUANTILE,
                "reference": f"the workdir's validation split, at most "
                             f"{OOD_REFERENCE_IMAGES} images"},
        "files": files, "bytes": sum(f["bytes"] for f in files.values()),
        "config": wd.read_stored_config(workdir),
    }
    sealed = mf.seal(manifest)
    text = json.dumps(sealed, indent=2, sort_keys=True, ensure_ascii=True, allow_nan=False)
    (folder / mf.MANIFEST_FILE).write_text(text + "\n")
    return sealed


def export(workdir: str | os.PathLike, out: str | os.PathLike, *, name: str | None = None,
           overwrite: bool = False) -> Path:
    """Write the bundle of ``workdir``'s finished model (the best checkpoint, as
    ``PoseEstimator.from_checkpoint`` restores it) to ``out``; returns ``out``.

    Raises:
      FileNotFoundError: no evaluation report, no config or templates.
      CheckpointError: no usable checkpoint, or no calibration fitted for it.
      DirectoryNotOwnedError, FileExistsError: ``check_out``.
    """
    workdir, out = Path(workdir), Path(out)
    replace = check_out(out, overwrite)  # before the minutes of loading and OOD scoring
    estimator = PoseEstimator.from_checkpoint(workdir)
    if estimator.calibration is None:
        raise mf.BundleError(f"{workdir} has no calibration fitted for its checkpoint "
                             f"{estimator.checkpoint}: run python -m experiments.evaluate "
                             f"--workdir={workdir} first")
    name = name or str(estimator.config.category)
    figures(workdir, str(estimator.config.category))  # a missing report fails before writing
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        _write(tmp, workdir, estimator, name)
        os.chmod(tmp, 0o777 & ~_umask())
        if replace:
            old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".old"))
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old)
        else:
            os.replace(tmp, out)  # onto an empty folder too
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
