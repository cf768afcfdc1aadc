"""Pose estimation for new images from a trained workdir.

    >>> est = PoseEstimator.from_checkpoint("runs/demo")
    >>> result = est.predict(crops)            # (B, H, W, 3) uint8 or float in [0, 1]
    >>> result["azimuth"], result["confidence"]

The m template views (``<workdir>/templates.npz``, written at training time) and their keypoint
descriptors are computed once in ``from_checkpoint`` and cached: ``predict`` runs only the
encoder on the query, the correspondence maps and the pose network.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import nnx

from mvkp_jax import correspondence, preprocess
from mvkp_jax.decoding import decode_angles
from mvkp_jax.models.pose_model import CorrespondencePoseModel, pose_bins
from mvkp_jax.train import checkpoint as ckpt
from mvkp_jax.train.experiment_state import abstract_train_state, load_config


def load_template_views(workdir: str | Path) -> dict[str, np.ndarray]:
    """The template views a workdir was trained with (images, keypoints, visibility, angles)."""
    path = Path(workdir) / "templates.npz"
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: it is written when stage 2 starts; "
                                "was this workdir trained with experiments.train?")
    try:
        with np.load(path) as f:
            return {k: f[k] for k in f.files}
    except (OSError, ValueError) as err:
        raise ckpt.CheckpointError(f"{path} is unreadable ({err})") from err


class PoseEstimator:
    """A trained model with cached template descriptors.

    Args:
      config: the experiment config.
      model: the trained ``CorrespondencePoseModel``.
      templates: ``load_template_views`` output.
      decode: "soft" or "argmax" angle decoding.
    """

    def __init__(self, config: ml_collections.ConfigDict, model: CorrespondencePoseModel,
                 templates: dict[str, np.ndarray], *, decode: str | None = None):
        self.config = config
        self.bins = pose_bins(config)
        self.image_size = int(config.data.image_size)
        self.decode = decode or str(config.pose.decode)
        self.workdir: Path | None = None
        model.eval()
        graphdef, state = nnx.split(model)
        self._graphdef, self._state = graphdef, state
        images = jnp.asarray(templates["image"], jnp.float32)
        keypoints = jnp.asarray(templates["keypoints"], jnp.float32)
        self._template_fn = jax.jit(self._template_descriptors)  # compiled once, reused
        self.template_desc = self._template_fn(state, images, keypoints)
        correspondence.check_finite("template descriptors", self.template_desc)
        self._predict = jax.jit(self._logits)

    @property
    def model(self) -> CorrespondencePoseModel:
        """The trained model (a fresh merge of the cached state)."""
        return nnx.merge(self._graphdef, self._state)

    def _template_descriptors(self, state, images, keypoints):
        return nnx.merge(self._graphdef, state).template_descriptors(images, keypoints)

    def _logits(self, state, images, template_desc):
        model = nnx.merge(self._graphdef, state)
        return model(images, template_desc)

    def logits_fn(self, images: jax.Array) -> dict[str, jax.Array]:
        """images (B, H, W, 3) float in [0, 1] -> logits, with the cached template descriptors."""
        return self._predict(self._state, images, self.template_desc)

    def logits_uncached(self, images: jax.Array, template_images: jax.Array,
                        template_keypoints: jax.Array) -> dict[str, jax.Array]:
        """Same as ``logits_fn`` but recomputing the template descriptors (for benchmarks)."""
        desc = self._template_fn(self._state, template_images, template_keypoints)
        return self._predict(self._state, images, desc)

    @classmethod
    def from_checkpoint(cls, workdir: str | Path, *, best: bool = True,
                        decode: str | None = None) -> "PoseEstimator":
        """Load ``<workdir>``'s stage-2 checkpoint (the best by validation MedErr if present)."""
        workdir = Path(workdir)
        config = load_config(workdir)
        model = CorrespondencePoseModel(config, rngs=nnx.Rngs(0))
        checkpointer = ckpt.Checkpointer(workdir, "pose")
        use_best = best and checkpointer.best_directory.exists()
        target = abstract_train_state(config, model, stage="pose")
        state, _ = checkpointer.restore(target, best=use_best)
        graphdef, _, _ = nnx.split(model, nnx.Param, ...)
        model = nnx.merge(graphdef, state.params, state.rest)
        estimator = cls(config, model, load_template_views(workdir), decode=decode)
        estimator.workdir = workdir
        return estimator

    def prepare(self, images: Any) -> np.ndarray:
        """(B, H, W, 3) or (H, W, 3) uint8 / float crops -> (B, S, S, 3) float32 in [0, 1].

        Crops that are not S x S (S = the trained input size) are resized, long side to S,
        with zero padding, as in training. Float crops must already be in [0, 1].
        """
        if isinstance(images, np.ndarray) and images.ndim == 3:
            images = images[None]
        out = []
        for i, image in enumerate(images):
            img = np.asarray(image)
            if img.ndim not in (2, 3):
                raise ValueError(f"image {i} must be (H, W, 3); got shape {img.shape}")
            img = preprocess.to_float_image(img)
            finite = img[np.isfinite(img)]
            # A 0-255 float image would otherwise be predicted silently as a saturated one.
            if finite.size and (finite.min() < -1e-3 or finite.max() > 1 + 1e-3):
                raise ValueError(f"image {i}: float images must be in [0, 1]; got values in "
                                 f"[{finite.min():g}, {finite.max():g}] (pass uint8 for 0-255)")
            if img.shape[:2] != (self.image_size, self.image_size):
                h, w = img.shape[:2]
                img, _, _ = preprocess.crop_and_resize(img, (0, 0, w, h), self.image_size)
            out.append(img)
        if not out:
            raise ValueError("predict needs at least one image")
        batch = np.stack(out).astype(np.float32)
        correspondence.check_finite("images", batch)
        return batch

    def predict(self, images: Any) -> dict[str, np.ndarray]:
        """Viewpoints of object crops.

        Args:
          images: (B, H, W, 3) uint8 or float in [0, 1] (or a list of (H, W, 3) crops).
        Returns:
          {"azimuth", "elevation", "tilt"}: (B,) degrees in the Pascal3D+ convention of
          ``mvkp_jax.geometry``; "confidence": (B,) the probability of the predicted bins.
        """
        batch = self.prepare(images)
        angles, confidence = decode_angles(self.logits_fn(jnp.asarray(batch)), self.bins,
                                           method=self.decode)
        angles = np.asarray(angles)
        return {"azimuth": angles[:, 0], "elevation": angles[:, 1], "tilt": angles[:, 2],
                "confidence": np.asarray(confidence)}

