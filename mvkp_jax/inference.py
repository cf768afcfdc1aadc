"""Pose estimation for new images from any trained workdir (the method or the baseline), or
from a model bundle (``mvkp_jax.pretrained``: a shipped model by name, or any by path).

    >>> est = PoseEstimator.from_checkpoint("runs/demo")
    >>> est = PoseEstimator.from_pretrained("chair")   # est.provenance: commit, figures, ...
    >>> result = est.predict(crops)            # (B, H, W, 3) uint8 or float in [0, 1]
    >>> result["azimuth"], result["confidence"]
    >>> est.predict_files(["a.png", "b.jpg"], boxes={"b.jpg": [10, 20, 200, 220]})

``experiment.restore_model`` is the one restore path of a workdir: evaluation and inference
both use it. It reads the parameters and batch statistics only, not the optimiser state; a
bundle holds nothing else.

For the method, the m template views (``workdir.load_templates``, written at training time)
and their keypoint descriptors are computed once in ``from_checkpoint`` and cached: ``predict`` runs
only the encoder on the query, the correspondence maps and the pose network. The baseline
needs no templates.

``confidence`` is P(geodesic error < pi/6), calibrated on the validation split (see
``mvkp_jax.calibration``); where the workdir has no usable ``calibration.json`` (or one fitted
for another checkpoint) it is the raw score and ``calibrated`` is False.

``ood_score`` (the method only) says how unlike the training crops an input is: 1 minus the
mean, over the m*N template keypoints, of how far the keypoint's best match stands out: the
peak relu-cosine similarity between its descriptor and the query's descriptor cells, less the
mean over the cells (``ood_statistic``); higher is more out of distribution. (The peak alone
let noise through: noise matches every keypoint fairly everywhere, a crop sharply somewhere.)
It comes with ``predict(..., ood=True)`` and by default from ``predict_files``, for one more
encoder pass. ``in_distribution`` is ``ood_score <= ood_threshold``, the ``OOD_QUANTILE``
quantile of the score over the workdir's validation images (at most
``OOD_REFERENCE_IMAGES``), computed on first use and kept in memory only: nothing is written
to the workdir (a bundle carries the threshold its export computed so). The baseline has no
templates, so both are unknown there (NaN and None), as is ``in_distribution`` when the
workdir's validation split cannot be read.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging
from flax import nnx

from mvkp_jax import correspondence, image_files, model_config, preprocess, runtime
from mvkp_jax import workdir as wd
from mvkp_jax.batching import map_batches
from mvkp_jax.calibration import THRESHOLD_DEG, PlattCalibration
from mvkp_jax.decoding import decode_angles, pose_score
from mvkp_jax.experiment import restore_model
from mvkp_jax.models.pose_model import CorrespondencePoseModel, ViewpointBaseline
from mvkp_jax.pretrained import load as bundles
from mvkp_jax.test_time_flip import with_test_time_flip

OUTPUT_KEYS = ("azimuth", "elevation", "tilt", "confidence", "raw_confidence", "calibrated")
OOD_KEYS = ("ood_score", "in_distribution")  # with ood=True (predict_files' default)
OOD_QUANTILE = 0.99
OOD_REFERENCE_IMAGES = 512
_UNSET = object()


def _usable_calibration(calibration: PlattCalibration | None, flip: bool,
                        checkpoint: Mapping[str, Any], folder: Path
                        ) -> PlattCalibration | None:
    """``calibration`` if it was fitted for this test-time flip setting and checkpoint, else
    None with a warning (confidence is then the raw score)."""
    if calibration is not None and calibration.test_time_flip != flip:
        logging.warning("%s was fitted with test_time_flip=%s, not %s: confidence is the "
                        "raw score (re-run experiments.evaluate to refit)",
                        wd.calibration_path(folder), calibration.test_time_flip, flip)
        return None
    if calibration is not None and calibration.checkpoint != checkpoint:
        logging.warning("%s was fitted for checkpoint %s, not the restored %s: "
                        "confidence is the raw score (re-run experiments.evaluate to "
                        "refit)", wd.calibration_path(folder), calibration.checkpoint,
                        checkpoint)
        return None
    return calibration


def ood_statistic(similarities: jax.Array) -> jax.Array:
    """relu-cosine similarity maps (B, h, w, m*N) -> (B,) in [0, 1]: 1 - mean over keypoints
    of (the map's peak - the map's mean). Low when every template keypoint matches one place
    of the query clearly better than the rest; high for a blank, noise or another object."""
    contrast = jnp.max(similarities, axis=(1, 2)) - jnp.mean(similarities, axis=(1, 2))
    return 1.0 - jnp.mean(contrast, axis=-1)


class PoseEstimator:
    """A trained model ready to predict: the method (with cached template descriptors) or
    the baseline.

    Args:
      config: the experiment config.
      model: a trained ``CorrespondencePoseModel`` or ``ViewpointBaseline``.
      templates: ``workdir.load_templates`` output (the method only).
      decode: "soft" or "argmax" angle decoding (default: the config's).
      calibration: maps raw scores to P(error < pi/6); None gives the raw score.
      test_time_flip: average the heads over each image and its left-right mirror
        (``mvkp_jax.test_time_flip``; twice the compute); None: ``pose.test_time_flip`` of
        the config.
    """

    def __init__(self, config: ml_collections.ConfigDict, model: nnx.Module,
                 templates: Mapping[str, np.ndarray] | None = None, *,
                 decode: str | None = None, calibration: PlattCalibration | None = None,
                 test_time_flip: bool | None = None):
        self.config = config
        self.bins = model_config.pose_bins(config)
        self.image_size = int(config.data.image_size)
        self.decode = decode or str(config.pose.decode)
        self.test_time_flip = model_config.uses_test_time_flip(config, test_time_flip)
        self.workdir: Path | None = None
        self.bundle: Path | None = None  # the model bundle it was loaded from
        self.checkpoint: dict[str, Any] = {}
        # Where the model came from: the bundle's manifest less its config, or the workdir.
        self.provenance: dict[str, Any] = {}
        self.calibration = calibration
        self.method = "baseline" if isinstance(model, ViewpointBaseline) else "method"
        model.eval()
        self._graphdef, self._state = nnx.split(model)
        self.templates = templates
        self.template_desc = None
        self._ood_threshold: Any = _UNSET
        if self.method == "method":
            if templates is None:
                raise ValueError("the method's PoseEstimator needs the template views")
            images = jnp.asarray(templates["image"], jnp.float32)
            keypoints = jnp.asarray(templates["keypoints"], jnp.float32)
            self._template_fn = jax.jit(self._template_descriptors)  # compiled once, reused
            self.template_desc = self._template_fn(self._state, images, keypoints)
            correspondence.check_finite("template descriptors", self.template_desc)
        self._predict = jax.jit(self._logits)
        self._decode_fn = jax.jit(self._angles_and_score, static_argnums=(3, 4))

    @property
    def model(self) -> nnx.Module:
        """The trained model (a fresh merge of the cached state)."""
        return nnx.merge(self._graphdef, self._state)

    @property
    def half_width(self) -> float:
        """Window of the raw score (degrees): the calibration's, else pi/6."""
        return self.calibration.half_width_deg if self.calibration else THRESHOLD_DEG

    def _template_descriptors(self, state, images, keypoints):
        return nnx.merge(self._graphdef, state).template_descriptors(images, keypoints)

    def _logits(self, state, images, template_desc):
        model = nnx.merge(self._graphdef, state)

        def logits(x):
            return model(x) if template_desc is None else model(x, template_desc)

        if self.test_time_flip:
            return with_test_time_flip(logits, self.bins)(images)
        return logits(images)

    def _ood_scores(self, state, images, template_desc):
        """(B, H, W, 3) -> ``ood_statistic`` (B,) of the un-flipped images; NaN for the
        baseline."""
        if template_desc is None:
            return jnp.full(images.shape[:1], jnp.nan, jnp.float32)
        model = nnx.merge(self._graphdef, state)
        sims = correspondence.similarity_maps(model.encoder(images), template_desc)
        return ood_statistic(sims)

    def _angles_and_score(self, state, images, template_desc, half_width, ood):
        logits = self._logits(state, images, template_desc)
        angles, _ = decode_angles(logits, self.bins, method=self.decode)
        score = pose_score(logits, self.bins, angles, half_width=half_width)
        if not ood:
            return angles, score, jnp.zeros_like(score)
        return angles, score, self._ood_scores(state, images, template_desc)

    def logits_fn(self, images: jax.Array) -> dict[str, jax.Array]:
        """images (B, H, W, 3) float in [0, 1] -> logits (with the cached template
        descriptors for the method; flip-averaged log-probabilities with
        ``test_time_flip``)."""
        return self._predict(self._state, images, self.template_desc)

    def logits_uncached(self, images: jax.Array, template_images: jax.Array,
                        template_keypoints: jax.Array) -> dict[str, jax.Array]:
        """Same as ``logits_fn`` but recomputing the template descriptors (for benchmarks)."""
        if self.method != "method":
            raise ValueError("the baseline has no template descriptors")
        desc = self._template_fn(self._state, template_images, template_keypoints)
        return self._predict(self._state, images, desc)

    @classmethod
    def from_checkpoint(cls, workdir: str | Path, *, best: bool = True,
                        decode: str | None = None, test_time_flip: bool | None = None,
                        compilation_cache: bool = True) -> PoseEstimator:
        """Load ``<workdir>``'s trained model (the best by validation MedErr if present).

        Serves both kinds of workdir ``experiments.train`` writes: the method (stage-2
        checkpoint plus templates) and the baseline. ``compilation_cache`` turns on JAX's
        persistent compilation cache (``runtime.enable_compilation_cache``) unless the
        process already has one, so a second process starts in seconds. ``test_time_flip``
        None takes the workdir config's; a calibration fitted with the other setting is not
        applied.
        """
        if compilation_cache and not jax.config.jax_compilation_cache_dir:
            runtime.enable_compilation_cache()
        workdir = Path(workdir)
        config, model, checkpoint = restore_model(workdir, best=best)
        templates = wd.load_templates(workdir) if isinstance(
            model, CorrespondencePoseModel) else None
        try:
            calibration = PlattCalibration.load(workdir)
        except ValueError as err:
            logging.warning("%s; confidence is the raw score", err)
            calibration = None
        flip = model_config.uses_test_time_flip(config, test_time_flip)
        calibration = _usable_calibration(calibration, flip, checkpoint, workdir)
        estimator = cls(config, model, templates, decode=decode, calibration=calibration,
                        test_time_flip=flip)
        estimator.workdir = workdir
        estimator.checkpoint = checkpoint
        estimator.provenance = {"workdir": str(workdir), "name": str(config.name),
                                "category": str(config.category),
                                "seed": int(config.seed), "checkpoint": checkpoint}
        return estimator

    @classmethod
    def from_pretrained(cls, name_or_path: str | os.PathLike, *, decode: str | None = None,
                        test_time_flip: bool | None = None, compilation_cache: bool = True
                        ) -> PoseEstimator:
        """Load a model bundle: a shipped model's name (``mvkp_jax/assets/pretrained/<name>``,
        ``python -m mvkp_jax.pretrained list``) or a bundle's folder
        (``mvkp_jax.pretrained.export``). Predicts as ``from_checkpoint`` of the workdir it
        was exported from; ``provenance`` holds its manifest (less the config).

        Raises:
          BundleError: not found; a file that fails its checksum (named); a bundle format
            or mvkp_jax range this installation does not read (both versions named).
        """
        if compilation_cache and not jax.config.jax_compilation_cache_dir:
            runtime.enable_compilation_cache()
        bundle = bundles.load(name_or_path)
        checkpoint = dict(bundle.manifest.get("checkpoint") or {})
        flip = model_config.uses_test_time_flip(bundle.config, test_time_flip)
        calibration = _usable_calibration(bundle.calibration, flip, checkpoint, bundle.path)
        estimator = cls(bundle.config, bundle.model, bundle.templates, decode=decode,
                        calibration=calibration, test_time_flip=flip)
        estimator.bundle = bundle.path
        estimator.checkpoint = checkpoint
        estimator.provenance = bundle.provenance
        estimator.ood_threshold = (bundle.manifest.get("ood") or {}).get("threshold")
        return estimator

    def _prepare_one(self, image: Any, name: str) -> np.ndarray:
        img = np.asarray(image)
        if img.ndim not in (2, 3):
            raise ValueError(f"{name} must be (H, W, 3); got shape {img.shape}")
        img = preprocess.to_float_image(img)
        image_files.check_image_side(*img.shape[:2], name)
        finite = img[np.isfinite(img)]
        # A 0-255 float image would otherwise be predicted silently as a saturated one.
        if finite.size and (finite.min() < -1e-3 or finite.max() > 1 + 1e-3):
            raise ValueError(f"{name}: float images must be in [0, 1]; got values in "
                             f"[{finite.min():g}, {finite.max():g}] (pass uint8 for 0-255)")
        if img.shape[:2] != (self.image_size, self.image_size):
            h, w = img.shape[:2]
            img, _, _ = preprocess.crop_and_resize(img, (0, 0, w, h), self.image_size)
        return img

    def prepare(self, images: Any) -> np.ndarray:
        """(B, H, W, 3), or one (H, W, 3) / (H, W) image, uint8 / float, NumPy or JAX, or a
        list of crops -> (B, S, S, 3) float32 in [0, 1].

        Crops that are not S x S (S = the trained input size) are resized, long side to S,
        with zero padding, as in training. Float crops must already be in [0, 1]. A crop
        whose shorter side is below ``image_files.MIN_IMAGE_SIDE`` is refused.
        """
        if isinstance(images, (np.ndarray, jax.Array)) and images.ndim in (2, 3):
            images = images[None]
        out = [self._prepare_one(image, f"image {i}") for i, image in enumerate(images)]
        if not out:
            raise ValueError("predict needs at least one image")
        batch = np.stack(out).astype(np.float32)
        correspondence.check_finite("images", batch)
        return batch

    def _run(self, batch: np.ndarray, batch_size: int | None, ood: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angles (B, 3), raw scores (B,) and OOD scores (B,; zeros unless ``ood``) of
        prepared crops, in chunks of ``batch_size`` (the last padded, so one compilation
        serves every chunk); None: one pass."""
        size = batch_size or len(batch)
        return map_batches(lambda x: tuple(self._decode_fn(self._state, x, self.template_desc,
                                                           float(self.half_width), ood)),
                           batch, size)

    @property
    def ood_threshold(self) -> float | None:
        """The ``OOD_QUANTILE`` quantile of ``ood_score`` over the workdir's validation
        images, computed on first use (None: the baseline, or no readable val split)."""
        if self._ood_threshold is _UNSET:
            self._ood_threshold = self._ood_reference_threshold()
        return self._ood_threshold

    @ood_threshold.setter
    def ood_threshold(self, value: float | None) -> None:
        self._ood_threshold = value

    def _ood_reference_threshold(self) -> float | None:
        if self.method != "method" or self.workdir is None:
            return None
        from mvkp_jax.data import sources  # only here: plain predict needs no data code

        try:
            if not sources.splits_ready(self.config, self.workdir):
                raise FileNotFoundError("the validation split is not in the workdir")
            images = sources.load_split(self.config, self.workdir, "val")["image"]
        except (OSError, ValueError, KeyError) as err:
            logging.warning("no ood threshold: %s", err)
            return None
        images = np.asarray(images[:OOD_REFERENCE_IMAGES], np.float32)
        if len(images) == 0:
            return None
        scores = self._run(images, 8, ood=True)[2]
        return float(np.quantile(scores, OOD_QUANTILE))

    def _outputs(self, angles: np.ndarray, raw: np.ndarray, ood: np.ndarray | None
                 ) -> dict[str, np.ndarray]:
        """``predict``'s dict; the ``OOD_KEYS`` only when ``ood`` (B,) is given."""
        raw = np.asarray(raw, np.float64)
        conf, calibrated = raw, np.zeros(len(raw), bool)
        if self.calibration is not None:
            with np.errstate(invalid="ignore", over="ignore"):
                cal = np.asarray(self.calibration(raw), np.float64)
            calibrated = np.isfinite(cal)  # a NaN is never written as a confidence
            conf = np.where(calibrated, cal, raw)
        out = {"azimuth": angles[:, 0], "elevation": angles[:, 1], "tilt": angles[:, 2],
               "confidence": conf, "raw_confidence": raw, "calibrated": calibrated}
        if ood is None:
            return out
        ood = np.asarray(ood, np.float64)
        threshold = self.ood_threshold if np.isfinite(ood).any() else None
        inside = np.array([None if threshold is None or not np.isfinite(o)
                           else bool(o <= threshold) for o in ood], dtype=object)
        return {**out, "ood_score": ood, "in_distribution": inside}

    def predict(self, images: Any, *, batch_size: int | None = None, ood: bool = False
                ) -> dict[str, np.ndarray]:
        """Viewpoints of object crops.

        Args:
          images: (B, H, W, 3) uint8 or float in [0, 1], one (H, W, 3) image, or a list of
            (H, W, 3) crops; NumPy or JAX.
          batch_size: run in padded chunks of this size (one compilation for any B);
            default one pass over all B.
          ood: also return the ``OOD_KEYS`` (one more encoder pass).
        Returns:
          (B,) arrays: "azimuth", "elevation", "tilt" degrees in the Pascal3D+ convention of
          ``mvkp_jax.geometry``; "confidence" P(geodesic error < pi/6) calibrated on the
          validation split; "raw_confidence" the uncalibrated ``decoding.pose_score``;
          "calibrated" (bool) whether "confidence" is calibrated (False: it is the raw score);
          with ``ood``, "ood_score" (float, NaN for the baseline) and "in_distribution"
          (object: True, False or None when unknown), the module docstring's input check.
        """
        angles, raw, scores = self._run(self.prepare(images), batch_size, ood)
        return self._outputs(angles, raw, scores if ood else None)

    def predict_files(self, paths: str | os.PathLike | Sequence[str | os.PathLike],
                      boxes: Mapping[str, Sequence[float]] | None = None, *,
                      batch_size: int = 8,
                      on_error: Callable[[str, Exception], None] | None = None,
                      ood: bool = True) -> dict[str, Any]:
        """Viewpoints of image files, decoded and cropped one at a time.

        Args:
          paths: image files (anything OpenCV decodes: PNG, JPEG, TIFF, ...), or one.
          boxes: maps a path (matched as resolved: ``./a.png`` is ``a.png``) or a file name
            (when one image has it) to [x1, y1, x2, y2] pixels of the upright image
            (``image_files.check_box``); that image is cropped to its box first, with the
            training preprocessing. Keys that match no image are logged as a warning.
          batch_size: images per forward pass (the last batch is padded).
          on_error: called with (path, error) for an image that cannot be used, which is
            then skipped; None raises ``image_files.ImageError`` naming the file.
          ood: also return the ``OOD_KEYS`` (``predict``).
        Returns:
          ``predict``'s keys for the images predicted, in input order, plus "image": their
          paths (str).
        """
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive; got {batch_size}")
        if isinstance(paths, (str, os.PathLike)):
            paths = [paths]  # one file, not the characters of its name
        paths = [os.fspath(p) for p in paths]
        boxes, unmatched = image_files.match_boxes(paths, boxes or {})
        if unmatched:
            logging.warning("%d box key(s) match no image: %s", len(unmatched),
                            ", ".join(unmatched))
        done: list[str] = []
        parts = [(np.zeros((0, 3), np.float32), np.zeros(0, np.float32),
                  np.zeros(0, np.float32))]
        crops: list[np.ndarray] = []

        def flush():
            if crops:
                parts.append(self._run(np.stack(crops), batch_size, ood))
                crops.clear()

        for path in paths:
            box = boxes.get(path)
            try:
                crop = image_files.load_crop(path, box, self.image_size)
            except (image_files.ImageError, ValueError, OSError) as err:
                if on_error is None:
                    if isinstance(err, image_files.ImageError):
                        raise
                    raise image_files.ImageError(f"{path}: {err}") from err
                on_error(path, err)
                continue
            crops.append(crop)
            done.append(path)
            if len(crops) == batch_size:
                flush()
        flush()
        angles, raw, scores = (np.concatenate(x) for x in zip(*parts))
        return {"image": done, **self._outputs(angles, raw, scores if ood else None)}
