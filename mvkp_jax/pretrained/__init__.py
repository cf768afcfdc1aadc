"""Pretrained models that ship: a trained workdir's finished model as a bundle folder.

  python -m mvkp_jax.pretrained export --workdir=runs/pretrained/chair --out=DIR
  python -m mvkp_jax.pretrained list
  python -m mvkp_jax.pretrained info chair
  >>> PoseEstimator.from_pretrained("chair")        # mvkp_jax.inference

A bundle (format ``manifest.FORMAT_VERSION``) holds ``model.json`` (the manifest: name,
category, full config, training commit, seeds, the evaluation's figures, training time,
OOD threshold, each file's size and SHA-256, the format and mvkp_jax range it needs),
``params.msgpack`` (parameters and batch statistics only: ``params``), ``templates.npz``
(the method's template views) and ``calibration.json``. Shipped bundles live in
``mvkp_jax/assets/pretrained/<name>/`` (package data); ``make pretrained CATEGORY=sofa
SEED=0`` trains one (``mvkp_jax/configs/pretrained.py``) and exports it there.

Modules: ``manifest`` (checksums, format, versions), ``params`` (the parameter file),
``export``, ``find`` (names and paths), ``load``, ``describe`` (provenance as text).
"""
