"""Build the workdir that ``experiments.rescore`` evaluates: a trained model's checkpoints,
templates and config, with ``data.root`` set to another synthetic set."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from mvkp_jax import atomic
from mvkp_jax import workdir as wd
from mvkp_jax.data import sources, synthetic_format
from mvkp_jax.errors import ConfigError

PROVENANCE = "rescored_from.json"


def _data_meta(root: Path, what: str) -> dict:
    """``root``'s meta.json, read by ``synthetic_format.load_synthetic`` (which checks the
    set is complete, uncorrupted and of this format); ``what`` names it in the error."""
    try:
        return synthetic_format.load_synthetic(root, "test").meta
    except (OSError, ValueError) as err:
        raise ConfigError(f"{what} {root} is not a complete synthetic set: {err}") from err


def make_rescore_workdir(workdir: str | Path, data_root: str | Path, out: str | Path) -> Path:
    """Write ``out``: ``workdir``'s model with its config's data set to ``data_root``.

    Raises:
      ConfigError: ``data_root`` is not a complete synthetic set, holds another category or
        image size, or shares the training set's seed (its instances may be training ones).
      FileExistsError: ``out`` exists.
    """
    workdir, data_root, out = Path(workdir), Path(data_root).resolve(), Path(out)
    if out.exists():
        raise FileExistsError(f"--out={out} exists: rescore writes a new workdir")
    config = wd.load_config(workdir)
    if config.data.source != "synthetic":
        raise ConfigError(f"{workdir} was trained on {config.data.source} data: rescore "
                          "scores synthetic-set models only")
    trained_root = sources.synthetic_root(config, workdir).resolve()
    meta = _data_meta(data_root, "--data_root")
    trained = _data_meta(trained_root, f"the training set of {workdir},")
    if (meta["category"], int(meta["image_size"])) != (config.category,
                                                       int(config.data.image_size)):
        raise ConfigError(f"{data_root} holds {meta['image_size']}px {meta['category']} "
                          f"images; {workdir} was trained on {config.data.image_size}px "
                          f"{config.category}")
    if int(meta["seed"]) == int(trained["seed"]) and data_root != trained_root:
        raise ConfigError(f"{data_root} was generated with the training set's seed "
                          f"({meta['seed']}): its test instances may be training instances "
                          "of the model (instance parameters come from (seed, index))")
    config.data.root = str(data_root)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        shutil.copytree(wd.checkpoints_dir(workdir), wd.checkpoints_dir(tmp))
        if wd.templates_path(workdir).exists():  # a baseline workdir has none
            shutil.copy2(wd.templates_path(workdir), wd.templates_path(tmp))
        wd.save_config(config, tmp)
        atomic.write_json(tmp / PROVENANCE, {"workdir": str(workdir.resolve()),
                                             "data_root": str(data_root)}, indent=2)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
