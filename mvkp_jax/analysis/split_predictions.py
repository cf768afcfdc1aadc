"""A trained model's per-image predictions of whole splits or seeded samples of them, as
``experiments.evaluate --splits`` saves them for ``experiments.analyze``.

Each split's predictions are ``scoring.evaluate``'s per-image arrays: predicted, true (B, 3)
degrees, error_deg (B,), instance (B,) where the split records it, confidence and
raw_confidence (B,) and index (B,), the images' indices in the split.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from mvkp_jax import scoring

SplitLoader = Callable[[str], dict[str, np.ndarray]]


def sample_indices(num_images: int, sample_size: int | None, seed: int) -> np.ndarray:
    """Sorted indices of a seeded uniform sample of ``sample_size`` of ``num_images`` images
    without replacement (all of them when there are no more, or ``sample_size`` is None)."""
    if sample_size is not None and sample_size < 1:
        raise ValueError(f"sample size must be >= 1; got {sample_size}")
    if sample_size is None or num_images <= sample_size:
        return np.arange(num_images)
    rng = np.random.default_rng([seed, num_images])
    return np.sort(rng.choice(num_images, size=sample_size, replace=False))


def predict_splits(predict_fn: scoring.PredictFn, load_split: SplitLoader,
                   splits: Sequence[str], *, sample_size: int | None = None, seed: int = 0
                   ) -> dict[str, dict[str, np.ndarray]]:
    """{split: per-image predictions (module docstring)} of each split's sample. Raises
    ValueError for no splits or an empty one."""
    if not splits:
        raise ValueError("give at least one split")
    out = {}
    for split in splits:
        arrays = load_split(split)
        if not len(arrays["image"]):
            raise ValueError(f"split {split!r} has no images")
        idx = sample_indices(len(arrays["image"]), sample_size, seed)
        predictions, _ = scoring.evaluate(
            predict_fn, {k: np.asarray(v)[idx] for k, v in arrays.items()
                         if k in ("image", "angles", "instance")})
        out[split] = {**predictions, "index": idx}
    return out


def metrics_of(predictions: dict[str, np.ndarray]) -> dict:
    """``scoring.evaluate``'s metrics, with 95% intervals, of saved per-image predictions
    (scored again from predicted and true, so they are the ones a fresh run gives)."""
    arrays = {"image": np.zeros(len(predictions["true"])), "angles": predictions["true"]}
    if "instance" in predictions:
        arrays["instance"] = predictions["instance"]
    _, metrics = scoring.evaluate(lambda _: {"angles": predictions["predicted"]}, arrays,
                                  intervals=True)
    return metrics
