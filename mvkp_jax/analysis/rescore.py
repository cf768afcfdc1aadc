"""Where ``experiments.evaluate --out`` writes: a new folder that holds a trained workdir's
config (``data.root`` pointing at the data scored, possibly another synthetic set) and
``evaluated_from.json``, and no checkpoints: the model is read from the workdir where it is.
The analyses (``experiments.analyze``) read such a folder as they read a workdir (its
``config.json`` and ``report/<split>_predictions.npz``).

Scoring another set (``other_set_config``) lets two models trained on different data (another
generator setting, other views per instance, another seed) be scored on the same images,
which a paired comparison needs.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

import ml_collections

from mvkp_jax import atomic
from mvkp_jax import workdir as wd
from mvkp_jax.data import sources, synthetic_format
from mvkp_jax.errors import ConfigError

PROVENANCE = "evaluated_from.json"


def _data_meta(root: Path, what: str) -> dict:
    """``root``'s meta.json, read by ``synthetic_format.load_synthetic`` (which checks the
    set is complete, uncorrupted and of this format); ``what`` names it in the error."""
    try:
        return synthetic_format.load_synthetic(root, "test").meta
    except (OSError, ValueError) as err:
        raise ConfigError(f"{what} {root} is not a complete synthetic set: {err}") from err


def other_set_config(workdir: str | Path, data_root: str | Path) -> ml_collections.ConfigDict:
    """``workdir``'s config with ``data.root`` set to the synthetic set ``data_root``.

    Its test instances must be unseen by the model: a set made with another seed draws every
    instance afresh, but one made with the same seed and other views per instance reuses
    instance parameters across splits (``synthetic.instance_params``).

    Raises:
      ConfigError: ``data_root`` is not a complete synthetic set, holds another category or
        image size, or shares the training set's seed (its instances may be training ones),
        or the workdir was not trained on synthetic data.
    """
    workdir, data_root = Path(workdir), Path(data_root).resolve()
    config = wd.load_config(workdir)
    if config.data.source != "synthetic":
        raise ConfigError(f"{workdir} was trained on {config.data.source} data: --data_root "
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
    return config


def new_output(out: str | Path, workdir: str | Path, config: ml_collections.ConfigDict,
               **provenance: Any) -> Path:
    """Create the folder ``out`` (which must not exist) with ``config`` (its synthetic data
    root made absolute, so that it resolves from ``out``) and ``PROVENANCE`` naming
    ``workdir`` and ``provenance``; built beside it and renamed when complete.

    Raises:
      FileExistsError: ``out`` exists.
    """
    workdir, out = Path(workdir), Path(out)
    if out.exists():
        raise FileExistsError(f"--out={out} exists: evaluate writes a new folder")
    config = config.copy_and_resolve_references()
    if config.data.source == "synthetic":
        config.data.root = str(sources.synthetic_root(config, workdir).resolve())
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        wd.save_config(config, tmp)
        atomic.write_json(tmp / PROVENANCE, {"workdir": str(workdir.resolve()), **provenance},
                          indent=2)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
