"""Calibrated confidence: P(geodesic error < pi/6) from the pose heads' raw score.

The raw score is ``decoding.pose_score`` (the heads' softmax mass within pi/6 of the decoded
angles, multiplied over the heads). Platt scaling maps it to a probability:

    confidence = sigmoid(a * logit(raw) + b)

with (a, b) fitted by maximum likelihood on the validation split's outcomes (geodesic error
< 30 degrees or not), using Platt's smoothed targets so that a split where every prediction is
right (or wrong) still gives a finite fit. The fit is monotone in the raw score, so it changes
no ranking; it only makes the number mean what it says. ``<workdir>/calibration.json`` holds
(a, b) and the checkpoint it was fitted for.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mvkp_jax import atomic
from mvkp_jax.workdir import calibration_path

THRESHOLD_DEG = 30.0  # pi/6
_EPS = 1e-7


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, np.float64), _EPS, 1.0 - _EPS)
    return np.log(p) - np.log1p(-p)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return np.exp(-np.logaddexp(0.0, -np.asarray(z, np.float64)))


@dataclasses.dataclass(frozen=True)
class PlattCalibration:
    """confidence = sigmoid(a * logit(raw) + b), fitted on ``n`` validation images.

    Attributes:
      a, b: the Platt parameters.
      n, num_correct: the fit's sample size and how many had error < ``threshold_deg``.
      threshold_deg: the error threshold of the event whose probability is returned.
      half_width_deg: the window of ``decoding.pose_score`` the raw scores were taken with.
      checkpoint: what the fit belongs to (e.g. {"stage": "pose", "step": 40, "best": true}).
      test_time_flip: whether the raw scores came from flip-averaged heads
        (``mvkp_jax.test_time_flip``); files written before the option existed lack it: False.
    """

    a: float
    b: float
    n: int
    num_correct: int
    threshold_deg: float = THRESHOLD_DEG
    half_width_deg: float = THRESHOLD_DEG
    checkpoint: dict[str, Any] = dataclasses.field(default_factory=dict)
    test_time_flip: bool = False

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """Raw scores (B,) in [0, 1] -> calibrated probabilities (B,)."""
        return _sigmoid(self.a * _logit(raw) + self.b)

    def save(self, workdir: str | Path) -> Path:
        """Write ``<workdir>/calibration.json`` atomically (temp file + rename)."""
        return atomic.write_json(calibration_path(workdir),
                                 {"method": "platt", **dataclasses.asdict(self)}, indent=2)

    @classmethod
    def load(cls, workdir: str | Path) -> PlattCalibration | None:
        """The workdir's calibration, or None when it has none."""
        path = calibration_path(workdir)
        if not path.exists():
            return None
        try:
            fields = json.loads(path.read_text())
            fields.pop("method", None)
            calibration = cls(**fields)
        except (json.JSONDecodeError, TypeError, AttributeError) as err:
            raise ValueError(f"{path} is not a calibration file ({err})") from err
        problem = calibration.problem()
        if problem is not None:
            raise ValueError(f"{path} cannot be used: {problem}")
        return calibration

    def problem(self) -> str | None:
        """Why this calibration cannot be applied (naming the field), or None."""
        def number(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        for name in ("a", "b", "threshold_deg", "half_width_deg"):
            if not number(getattr(self, name)):
                return f"{name} must be a finite number; got {getattr(self, name)!r}"
        for name in ("threshold_deg", "half_width_deg"):
            if not 0 < getattr(self, name) <= 180:
                return f"{name} must be in (0, 180] degrees; got {getattr(self, name)!r}"
        for name in ("n", "num_correct"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                return f"{name} must be a count (an integer >= 0); got {value!r}"
        if not isinstance(self.checkpoint, dict):
            return f"checkpoint must be an object; got {self.checkpoint!r}"
        if not isinstance(self.test_time_flip, bool):
            return f"test_time_flip must be true or false; got {self.test_time_flip!r}"
        return None


def fit_platt(raw: np.ndarray, correct: np.ndarray, *, l2: float = 1e-4,
              **fields: Any) -> PlattCalibration:
    """Fit Platt scaling of raw scores (N,) to outcomes ``correct`` (N,) bool.

    ``fields`` go to ``PlattCalibration`` (threshold_deg, half_width_deg, checkpoint,
    test_time_flip). A tiny L2 penalty on ``a`` keeps the fit unique when all raw scores are
    equal.
    """
    from scipy import optimize  # only fitting needs it; inference should not import it

    x = _logit(raw)
    y = np.asarray(correct, bool)
    if x.shape != y.shape or x.ndim != 1 or x.size == 0:
        raise ValueError(f"raw and correct must be non-empty (N,) arrays; got {x.shape} and "
                         f"{y.shape}")
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    t = np.where(y, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))

    def loss(params):
        a, b = params
        z = a * x + b
        # Cross-entropy with soft targets: log(1 + e^z) - t z, computed stably.
        value = np.sum(np.logaddexp(0.0, z) - t * z) + l2 * a * a
        g = _sigmoid(z) - t
        return value, np.array([np.sum(g * x) + 2 * l2 * a, np.sum(g)])

    result = optimize.minimize(loss, np.array([1.0, 0.0]), jac=True, method="L-BFGS-B")
    a, b = (float(v) for v in result.x)
    return PlattCalibration(a=a, b=b, n=int(y.size), num_correct=n_pos, **fields)


def expected_calibration_error(confidence: np.ndarray, correct: np.ndarray, *,
                               num_bins: int = 10) -> float:
    """ECE: sum over equal-width confidence bins of |accuracy - mean confidence| * share."""
    table = reliability_table(confidence, correct, num_bins=num_bins)
    n = table["count"].sum()
    keep = table["count"] > 0
    gaps = np.abs(table["accuracy"][keep] - table["confidence"][keep])
    return float(np.sum(gaps * table["count"][keep]) / n)


def ece_if_calibrated(confidence: np.ndarray, *, num_bins: int = 10, num_draws: int = 2000,
                      seed: int = 0) -> dict[str, float]:
    """The ECE that a PERFECTLY calibrated model with these confidences (N,) would show on N
    test images: outcomes drawn as Bernoulli(confidence), ``num_draws`` times.

    ECE on a finite set is biased upwards: each bin's accuracy carries binomial noise, and the
    estimator adds its absolute value. This is the level below which a measured ECE cannot
    tell miscalibration from that noise (e.g. about 0.05 at N = 300).
    Returns: {"median", "q90"} of the simulated ECEs, and the N they are for.
    """
    conf = np.asarray(confidence, np.float64).ravel()
    if conf.size == 0 or not np.all((conf >= 0) & (conf <= 1)):
        raise ValueError("confidence must be a non-empty array of probabilities in [0, 1]")
    rng = np.random.default_rng(seed)
    draws = np.array([expected_calibration_error(conf, rng.random(conf.size) < conf,
                                                 num_bins=num_bins)
                      for _ in range(int(num_draws))])
    return {"median": float(np.median(draws)), "q90": float(np.quantile(draws, 0.9)),
            "n": int(conf.size)}


def reliability_table(confidence: np.ndarray, correct: np.ndarray, *, num_bins: int = 10
                      ) -> dict[str, np.ndarray]:
    """Per equal-width bin of [0, 1]: edges (num_bins + 1,), count, mean confidence and
    accuracy (num_bins,); empty bins have NaN confidence and accuracy."""
    c = np.asarray(confidence, np.float64)
    y = np.asarray(correct, bool)
    if c.shape != y.shape or c.ndim != 1 or c.size == 0:
        raise ValueError(f"confidence and correct must be non-empty (N,) arrays; got "
                         f"{c.shape} and {y.shape}")
    edges = np.linspace(0.0, 1.0, num_bins + 1)
    idx = np.clip(np.digitize(c, edges[1:-1]), 0, num_bins - 1)
    count = np.bincount(idx, minlength=num_bins)
    with np.errstate(invalid="ignore"):
        conf = np.bincount(idx, weights=c, minlength=num_bins) / count
        acc = np.bincount(idx, weights=y, minlength=num_bins) / count
    return {"edges": edges, "count": count, "confidence": conf, "accuracy": acc}


def accuracy_vs_coverage(confidence: np.ndarray, correct: np.ndarray,
                         coverages=(0.1, 0.25, 0.5, 0.75, 1.0)) -> dict[str, list[float]]:
    """Accuracy of the most confident ``coverage`` share of the images, for each coverage.

    Returns {"coverage": [...], "accuracy": [...]}; ties in confidence keep input order.
    """
    c = np.asarray(confidence, np.float64)
    y = np.asarray(correct, bool)
    order = np.argsort(-c, kind="stable")
    ranked = y[order]
    acc = [float(ranked[:max(1, int(np.ceil(f * len(c))))].mean()) for f in coverages]
    return {"coverage": [float(f) for f in coverages], "accuracy": acc}
