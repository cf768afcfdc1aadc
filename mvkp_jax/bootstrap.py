"""Bootstrap intervals for viewpoint metrics, so that scores on a few hundred test images are
read together with their sampling noise.

``metric_intervals(errors)`` gives percentile-bootstrap intervals of MedErr and Acc_pi/6,
pi/8 and pi/12 on one test set. ``paired_difference(errors_a, errors_b)`` gives the
difference between two models scored on the SAME images, resampling images jointly (paired):
far tighter than comparing two separate intervals, and what an ablation table should show.
The ``seeded_*`` functions do the same over several training seeds (a two-level bootstrap).

Where several images show one object (a synthetic set renders 8 views of each model), the
images are not independent draws: pass ``groups`` (an id per image, e.g. the instance id) and
whole groups are resampled instead (a cluster bootstrap), which widens the interval to what
another draw of objects would give. Every function here takes them; a negative id (object not
known) is a group of its own.

Example:
  >>> d = paired_difference(errors_m3, errors_m1)["med_err"]  # m=3 minus m=1, degrees
  >>> d["difference"], d["low"], d["high"]
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from mvkp_jax.metrics import ACC_THRESHOLDS_DEG


def _median_error(errors: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.median(errors, axis=axis)


def _accuracy_below(threshold_deg: float):
    def accuracy(errors: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.mean(errors < threshold_deg, axis=axis)
    return accuracy


# The statistics bootstrapped, by the key ``metrics.viewpoint_metrics`` gives them.
STATISTICS = {"med_err": _median_error,
              **{key: _accuracy_below(t) for key, t in ACC_THRESHOLDS_DEG.items()}}


def _errors(name: str, value: ArrayLike) -> np.ndarray:
    err = np.asarray(value, dtype=np.float64)
    if err.ndim != 1 or err.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 errors; got shape {err.shape}")
    if not np.all(np.isfinite(err)):
        raise ValueError(f"{name} has {int(np.sum(~np.isfinite(err)))} non-finite values")
    return err


def _bootstrap(data: tuple[np.ndarray, ...], statistic, *, paired: bool, level: float,
               num_resamples: int, seed: int) -> tuple[float, float]:
    result = stats.bootstrap(data, statistic, vectorized=True, paired=paired, axis=-1,
                             n_resamples=num_resamples, confidence_level=level,
                             method="percentile", rng=np.random.default_rng(seed))
    interval = result.confidence_interval
    return float(interval.low), float(interval.high)


def known_groups(groups: ArrayLike | None) -> np.ndarray | None:
    """``groups`` as an array, or None when absent, when no image's group is known (every id
    negative: real photographs carry instance -1, ``data.real``) or when they form a single
    group (a cluster bootstrap needs two; the functions here give NaN for one), so that
    callers resample images instead and say so."""
    if groups is None:
        return None
    g = np.asarray(groups)
    if np.issubdtype(g.dtype, np.number) and not np.any(g >= 0):
        return None
    if _one_group(_group_ids("groups", g, g.size)):
        return None
    return g


def _group_ids(name: str, groups: ArrayLike | None, size: int) -> np.ndarray | None:
    """(B,) ids 0..G-1 of each image's group, or None (every image its own group). A
    negative id (the object is not known) puts its image in a group of its own."""
    if groups is None:
        return None
    g = np.asarray(groups)
    if g.shape != (size,):
        raise ValueError(f"{name} must give one group id per image: shape ({size},); got "
                         f"{g.shape}")
    ids = np.unique(g, return_inverse=True)[1].ravel()
    if np.issubdtype(g.dtype, np.number) and np.any(g < 0):
        alone = g < 0
        ids = np.where(alone, ids.max() + 1 + np.cumsum(alone), ids)
        ids = np.unique(ids, return_inverse=True)[1].ravel()
    return ids


def group_sums(groups: ArrayLike | None, *arrays: ArrayLike) -> tuple[np.ndarray, ...]:
    """Each (B,) array summed within each image's group -> (G,) arrays (a negative id: a
    group of its own), or the arrays unchanged when ``groups`` is None. A ratio of sums (PCK:
    hits over counted points) over resampled groups is then the cluster bootstrap of that
    ratio over images."""
    values = [np.asarray(a, np.float64) for a in arrays]
    ids = _group_ids("groups", groups, values[0].shape[0]) if groups is not None else None
    if ids is None:
        return tuple(values)
    return tuple(np.bincount(ids, weights=v, minlength=int(ids.max()) + 1) for v in values)


def _group_id_pair(groups_a: ArrayLike | None, groups_b: ArrayLike | None, size_a: int,
                   size_b: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``_group_ids`` of two image sets, given for both or for neither."""
    ids_a, ids_b = _group_ids("groups_a", groups_a, size_a), _group_ids("groups_b", groups_b,
                                                                        size_b)
    if (ids_a is None) != (ids_b is None):
        raise ValueError("give groups_a and groups_b together, or neither")
    return ids_a, ids_b


def _one_group(*ids: np.ndarray | None) -> bool:
    """Whether a grouped image set holds one group (one object): resampling it cannot show
    any spread, so its interval is undefined (NaN) rather than zero wide."""
    return any(i is not None and int(i.max()) == 0 for i in ids)


_UNDEFINED = (float("nan"), float("nan"))


def _resample_weights(ids: np.ndarray, num_resamples: int, rng: np.random.Generator
                      ) -> np.ndarray:
    """(R, B) how often each image is drawn when its groups are resampled with replacement."""
    count = int(ids.max()) + 1
    return rng.multinomial(count, np.full(count, 1.0 / count), size=num_resamples)[:, ids]


def _weighted_median(errors: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(R,) ``np.median`` of each resample, given as (R, B) draw counts of the (B,) errors."""
    order = np.argsort(errors)
    sorted_errors, cumulative = errors[order], np.cumsum(weights[:, order], axis=1)
    total = cumulative[:, -1:]
    low = np.argmax(cumulative > (total - 1) // 2, axis=1)  # the middle one or two draws
    high = np.argmax(cumulative > total // 2, axis=1)
    return 0.5 * (sorted_errors[low] + sorted_errors[high])


def _weighted_accuracy(errors: np.ndarray, weights: np.ndarray, threshold_deg: float
                       ) -> np.ndarray:
    """(R,) fraction of each resample's (R, B) draws with an error below ``threshold_deg``."""
    return (weights * (errors < threshold_deg)).sum(axis=1) / weights.sum(axis=1)


def _weighted_statistics(errors: np.ndarray, weights: np.ndarray) -> dict[str, np.ndarray]:
    """Each of ``STATISTICS`` over every resample: key -> (R,)."""
    out = {"med_err": _weighted_median(errors, weights)}
    for key, threshold in ACC_THRESHOLDS_DEG.items():
        out[key] = _weighted_accuracy(errors, weights, threshold)
    return out


def _percentile_interval(draws: np.ndarray, level: float, *ids: np.ndarray | None
                         ) -> tuple[float, float]:
    """The central ``level`` interval of ``draws``; NaN where a resampled set of ``ids``
    holds one object (``_one_group``)."""
    if _one_group(*ids):
        return _UNDEFINED
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.nanpercentile(draws, [tail, 100.0 - tail])
    return float(low), float(high)


def metric_intervals(errors_deg: ArrayLike, *, groups: ArrayLike | None = None,
                     level: float = 0.95, num_resamples: int = 2000, seed: int = 0
                     ) -> dict[str, tuple[float, float]]:
    """``{"med_err": (low, high), "acc_pi_6": (low, high), "acc_pi_8": ..., "acc_pi_12": ...}``
    for (B,) errors in degrees; ``groups`` (B,): resample these (e.g. instances), not images."""
    err = _errors("errors_deg", errors_deg)
    ids = _group_ids("groups", groups, err.size)
    if _one_group(ids):
        return {key: _UNDEFINED for key in STATISTICS}
    if ids is not None:
        weights = _resample_weights(ids, num_resamples, np.random.default_rng(seed))
        return {key: _percentile_interval(draws, level)
                for key, draws in _weighted_statistics(err, weights).items()}
    return {key: _bootstrap((err,), statistic, paired=False, level=level,
                            num_resamples=num_resamples, seed=seed)
            for key, statistic in STATISTICS.items()}


def paired_difference(errors_a: ArrayLike, errors_b: ArrayLike, *,
                      groups: ArrayLike | None = None, level: float = 0.95,
                      num_resamples: int = 2000, seed: int = 0) -> dict[str, dict[str, float]]:
    """Metric of A minus metric of B, with its paired-bootstrap interval.

    Args:
      errors_a, errors_b: (B,) errors in degrees of two models on the same B images, in the
        same order.
      groups: (B,) each image's group (e.g. instance id): resample groups, not images.
    Returns:
      ``{"med_err": {"difference", "low", "high"}, "acc_pi_6": {...}, "acc_pi_8": ...,
      "acc_pi_12": ...}``; an interval that excludes 0 means the difference is unlikely to be
      test-set noise.
    """
    a, b = _errors("errors_a", errors_a), _errors("errors_b", errors_b)
    if a.shape != b.shape:
        raise ValueError(f"paired errors need the same images: shapes {a.shape} and {b.shape}")
    ids = _group_ids("groups", groups, a.size)
    if ids is not None:
        return _grouped_differences(a, b, ids, ids, level=level, num_resamples=num_resamples,
                                    seed=seed)
    return _differences(a, b, paired=True, level=level, num_resamples=num_resamples,
                        seed=seed)


def independent_difference(errors_a: ArrayLike, errors_b: ArrayLike, *,
                           groups_a: ArrayLike | None = None, groups_b: ArrayLike | None = None,
                           level: float = 0.95, num_resamples: int = 2000, seed: int = 0
                           ) -> dict[str, dict[str, float]]:
    """Metric of A minus metric of B on two DIFFERENT image sets, each resampled on its own
    (e.g. models trained and tested on two versions of a generator): ``paired_difference``'s
    output, with the wider interval of unpaired data.

    Args:
      errors_a, errors_b: (A,) and (B,) errors in degrees.
      groups_a, groups_b: each image's group (both or neither): resample groups, not images.
    """
    a, b = _errors("errors_a", errors_a), _errors("errors_b", errors_b)
    ids_a, ids_b = _group_id_pair(groups_a, groups_b, a.size, b.size)
    if ids_a is not None:
        return _grouped_differences(a, b, ids_a, ids_b, level=level,
                                    num_resamples=num_resamples, seed=seed)
    return _differences(a, b, paired=False, level=level, num_resamples=num_resamples,
                        seed=seed)


def _grouped_differences(a: np.ndarray, b: np.ndarray, ids_a: np.ndarray, ids_b: np.ndarray,
                         *, level: float, num_resamples: int, seed: int
                         ) -> dict[str, dict[str, float]]:
    """``_differences`` resampling groups; ``ids_a is ids_b``: paired (one draw for both)."""
    rng = np.random.default_rng(seed)
    weights_a = _resample_weights(ids_a, num_resamples, rng)
    weights_b = weights_a if ids_b is ids_a else _resample_weights(ids_b, num_resamples, rng)
    draws_a, draws_b = _weighted_statistics(a, weights_a), _weighted_statistics(b, weights_b)
    out = {}
    for key, statistic in STATISTICS.items():
        low, high = _percentile_interval(draws_a[key] - draws_b[key], level, ids_a, ids_b)
        out[key] = {"difference": float(statistic(a) - statistic(b)), "low": low, "high": high}
    return out


def _differences(a: np.ndarray, b: np.ndarray, *, paired: bool, level: float,
                 num_resamples: int, seed: int) -> dict[str, dict[str, float]]:
    """Each statistic of A minus that of B, with its bootstrap interval."""
    out = {}
    for key, statistic in STATISTICS.items():
        def difference(x, y, axis=-1, statistic=statistic):
            return statistic(x, axis=axis) - statistic(y, axis=axis)
        low, high = _bootstrap((a, b), difference, paired=paired, level=level,
                               num_resamples=num_resamples, seed=seed)
        out[key] = {"difference": float(difference(a, b)), "low": low, "high": high}
    return out


def accuracy_ratio(errors_a: ArrayLike, errors_b: ArrayLike, *,
                   groups_a: ArrayLike | None = None, groups_b: ArrayLike | None = None,
                   threshold_deg: float = ACC_THRESHOLDS_DEG["acc_pi_6"], level: float = 0.95,
                   num_resamples: int = 2000, seed: int = 0) -> dict[str, float | None]:
    """Acc at ``threshold_deg`` of A over that of B, two DIFFERENT image sets (e.g. a shifted
    test split over the in-family one), each resampled on its own.

    Args:
      errors_a, errors_b: (A,) and (B,) errors in degrees.
      groups_a, groups_b: each image's group (both or neither, e.g. instance ids): resample
        groups, not images. Without them, images of one model seen from several views are
        resampled as independent, and the interval is too narrow.
    Returns:
      ``{"ratio", "low", "high"}``; all None when B has no error below the threshold.
    """
    a, b = _errors("errors_a", errors_a), _errors("errors_b", errors_b)
    if not np.any(b < threshold_deg):
        return {"ratio": None, "low": None, "high": None}
    ids_a, ids_b = _group_id_pair(groups_a, groups_b, a.size, b.size)
    if ids_a is not None:
        rng = np.random.default_rng(seed)
        acc_a, acc_b = (_weighted_accuracy(x, _resample_weights(ids, num_resamples, rng),
                                           threshold_deg)
                        for x, ids in ((a, ids_a), (b, ids_b)))
        with np.errstate(divide="ignore", invalid="ignore"):
            low, high = _percentile_interval(acc_a / np.where(acc_b > 0, acc_b, np.nan),
                                             level, ids_a, ids_b)
        return {"ratio": float(np.mean(a < threshold_deg) / np.mean(b < threshold_deg)),
                "low": low, "high": high}

    def ratio(x, y, axis=-1):
        below = np.mean(y < threshold_deg, axis=axis)
        return np.mean(x < threshold_deg, axis=axis) / np.where(below > 0, below, np.nan)

    low, high = _bootstrap((a, b), ratio, paired=False, level=level,
                           num_resamples=num_resamples, seed=seed)
    return {"ratio": float(ratio(a, b)), "low": low, "high": high}


def paired_ratio_difference(shifted_a: ArrayLike, base_a: ArrayLike, shifted_b: ArrayLike,
                            base_b: ArrayLike, **kwargs) -> dict[str, float | None]:
    """``ratio_difference`` of two models scored on the SAME shifted images and the same
    in-family images (both paired)."""
    return ratio_difference(shifted_a, base_a, shifted_b, base_b, paired_shifted=True,
                            paired_base=True, **kwargs)


def ratio_difference(shifted_a: ArrayLike, base_a: ArrayLike, shifted_b: ArrayLike,
                     base_b: ArrayLike, *, paired_shifted: bool, paired_base: bool,
                     groups: tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike] | None = None,
                     threshold_deg: float = ACC_THRESHOLDS_DEG["acc_pi_6"],
                     level: float = 0.95, num_resamples: int = 2000, seed: int = 0
                     ) -> dict[str, float | None]:
    """How much better model A keeps its accuracy on a shifted split than model B:
    Acc(shifted_a) / Acc(base_a) minus Acc(shifted_b) / Acc(base_b), at ``threshold_deg``.

    Args:
      shifted_a, shifted_b: (S_a,) and (S_b,) errors in degrees of A and B on a shifted split.
      base_a, base_b: (N_a,) and (N_b,) errors of A and B on an in-family split.
      paired_shifted, paired_base: whether A and B scored the same images (in the same order)
        on that split; then both models' errors on an image are resampled together, else
        each model's images on their own.
      groups: each image's group for (shifted_a, base_a, shifted_b, base_b), e.g. instance
        ids: resample groups, not images (a paired split uses A's).
    Returns:
      ``{"difference", "low", "high"}``, the percentile-bootstrap interval from resampling
      each image set on its own; all None when a model has no error below the threshold
      in-family.
    """
    sa, sb = _errors("shifted_a", shifted_a), _errors("shifted_b", shifted_b)
    ba, bb = _errors("base_a", base_a), _errors("base_b", base_b)
    if (paired_shifted and sa.shape != sb.shape) or (paired_base and ba.shape != bb.shape):
        raise ValueError(f"paired errors need the same images: shifted {sa.shape} and "
                         f"{sb.shape}, in-family {ba.shape} and {bb.shape}")
    if not (np.any(ba < threshold_deg) and np.any(bb < threshold_deg)):
        return {"difference": None, "low": None, "high": None}
    rng = np.random.default_rng(seed)
    if groups is not None and (len(groups) != 4 or any(g is None for g in groups)):
        raise ValueError("groups must give all four image sets' group ids, or be None")
    ids = (None,) * 4 if groups is None else tuple(
        _group_ids(f"groups[{i}]", g, x.size) for i, (g, x) in enumerate(zip(groups,
                                                                             (sa, ba, sb, bb))))

    def resampled_accuracies(a: np.ndarray, b: np.ndarray, paired: bool, ids_a, ids_b
                             ) -> np.ndarray:
        """(2, num_resamples) Acc of A and B over resampled images (or groups)."""
        if ids_a is not None:
            weights_a = _resample_weights(ids_a, num_resamples, rng)
            weights_b = weights_a if paired else _resample_weights(ids_b, num_resamples, rng)
            return np.stack([_weighted_accuracy(a, weights_a, threshold_deg),
                             _weighted_accuracy(b, weights_b, threshold_deg)])
        idx_a = rng.integers(0, a.size, (num_resamples, a.size))
        idx_b = idx_a if paired else rng.integers(0, b.size, (num_resamples, b.size))
        return np.stack([(a[idx_a] < threshold_deg).mean(-1),
                         (b[idx_b] < threshold_deg).mean(-1)])

    def difference(shifted_acc: np.ndarray, base_acc: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = shifted_acc / np.where(base_acc > 0, base_acc, np.nan)
        return ratio[0] - ratio[1]

    draws = difference(resampled_accuracies(sa, sb, paired_shifted, ids[0], ids[2]),
                       resampled_accuracies(ba, bb, paired_base, ids[1], ids[3]))
    low, high = _percentile_interval(draws, level, *ids)
    point = difference(np.array([np.mean(sa < threshold_deg), np.mean(sb < threshold_deg)]),
                       np.array([np.mean(ba < threshold_deg), np.mean(bb < threshold_deg)]))
    return {"difference": float(point), "low": low, "high": high}


def _seeded_arrays(*arrays: ArrayLike) -> list[np.ndarray]:
    out = [np.asarray(x, np.float64) for x in arrays]
    if out[0].ndim != 2 or any(x.shape != out[0].shape for x in out):
        raise ValueError("seeded errors must be (S, B) arrays of one shape; got "
                         f"{[x.shape for x in out]}")
    for name, x in zip(("errors_a", "errors_b"), out):
        _errors(name, x.ravel())
    return out


def _column_sampler(size: int, ids: np.ndarray | None):
    """``draw(rng)`` -> (1, L) indices of one resample of ``size`` images: ``size`` images
    with replacement (L = size), or, given ids (B,) 0..G-1, G whole groups with replacement,
    each bringing all its images (L varies with the groups drawn)."""
    if ids is None:
        return lambda rng: rng.integers(0, size, size)[None, :]
    order = np.argsort(ids, kind="stable")
    sizes = np.bincount(ids)
    starts = np.cumsum(sizes) - sizes  # where each group's images begin in ``order``

    def draw(rng: np.random.Generator) -> np.ndarray:
        drawn = rng.integers(0, sizes.size, sizes.size)
        lengths = sizes[drawn]
        ends = np.cumsum(lengths)
        offsets = np.repeat(starts[drawn] - (ends - lengths), lengths)
        return order[offsets + np.arange(ends[-1])][None, :]
    return draw


def _two_level(value, shape: tuple[int, int], *, groups: ArrayLike | None, level: float,
               num_resamples: int, seed: int):
    """Percentile interval (low, high) of ``value(rows, cols)`` (the mean over the drawn seeds
    of a per-seed statistic, a scalar or an array) when seeds and, independently, one shared
    set of images (or, with ``groups`` (B,), of whole groups) are resampled; rows (S, 1) and
    cols (1, L) index the (S, B) errors."""
    s_count, n = shape
    ids = _group_ids("groups", groups, n)
    if _one_group(ids):  # value's shape, all NaN
        undefined = np.full(np.shape(value(np.zeros((1, 1), int), np.zeros((1, 1), int))),
                            np.nan)
        return undefined, undefined
    columns = _column_sampler(n, ids)
    rng = np.random.default_rng(seed)
    draws = np.array([value(rng.integers(0, s_count, s_count)[:, None], columns(rng))
                      for _ in range(num_resamples)])
    tail = (1.0 - level) / 2.0
    return np.quantile(draws, tail, axis=0), np.quantile(draws, 1.0 - tail, axis=0)


def seeded_interval(errors: ArrayLike, *, groups: ArrayLike | None = None,
                    level: float = 0.95, num_resamples: int = 2000, seed: int = 0
                    ) -> dict[str, dict[str, float]]:
    """A metric's mean over training seeds, with a two-level bootstrap interval.

    Args:
      errors: (S, B) errors in degrees; row s is the run with seed s on the same B images.
      groups: (B,) each image's group (e.g. instance id): resample groups, not images.
    Returns:
      ``{"med_err": {...}, "acc_pi_6": {...}, "acc_pi_8": ..., "acc_pi_12": ...}``, each
      {"value" (mean over seeds), "low", "high", "per_seed": [S floats], "seed_sd" (ddof 1;
      0 with one seed)}. The interval resamples seeds with replacement and, independently,
      the test images.
    """
    (e,) = _seeded_arrays(errors)
    out = {}
    for key, statistic in STATISTICS.items():
        per_seed = statistic(e, axis=-1)
        low, high = _two_level(lambda r, c, f=statistic: np.mean(f(e[r, c], axis=-1)),
                               e.shape, groups=groups, level=level,
                               num_resamples=num_resamples, seed=seed)
        out[key] = _over_seeds("value", per_seed, float(low), float(high))
    return out


def seeded_difference(errors_a: ArrayLike, errors_b: ArrayLike, *,
                      groups: ArrayLike | None = None, level: float = 0.95,
                      num_resamples: int = 2000, seed: int = 0) -> dict[str, dict[str, float]]:
    """Metric of A minus metric of B over several training seeds, with its interval.

    The point estimate is the mean over seeds of each seed's paired difference. The interval
    is a two-level percentile bootstrap: each resample draws seeds with replacement and,
    independently, one set of test images shared by every seed and both models (the images
    are the same for all runs), so it carries both the seed-to-seed and the test-set noise.

    Args:
      errors_a, errors_b: (S, B) errors in degrees: row s is the run with seed s, column i
        the same test image in every row and in both arrays.
      groups: (B,) each image's group (e.g. instance id): the images drawn are those of
        whole groups drawn with replacement, since views of one object are not independent.
    Returns:
      ``{"med_err": {...}, "acc_pi_6": {...}, "acc_pi_8": ..., "acc_pi_12": ...}``, each
      {"difference", "low", "high", "per_seed": [S floats], "seed_sd": float} (seed_sd: the
      spread of the per-seed differences, ddof 1; 0 with one seed).
    """
    a, b = _seeded_arrays(errors_a, errors_b)
    out = {}
    for key, statistic in STATISTICS.items():
        def diff(r, c, f=statistic):
            return np.mean(f(a[r, c], axis=-1) - f(b[r, c], axis=-1))
        per_seed = statistic(a, axis=-1) - statistic(b, axis=-1)
        low, high = _two_level(diff, a.shape, groups=groups, level=level,
                               num_resamples=num_resamples, seed=seed)
        out[key] = _over_seeds("difference", per_seed, float(low), float(high))
    return out


def seeded_curve_difference(errors_a: ArrayLike, errors_b: ArrayLike,
                            thresholds_deg: ArrayLike | None = None, *,
                            groups: ArrayLike | None = None, level: float = 0.95,
                            num_resamples: int = 2000, seed: int = 0) -> dict[str, list]:
    """Acc_theta of A minus Acc_theta of B along the whole curve, over several seeds.

    The precision comparison of the paper's Acc-theta figure: at each theta the mean over
    seeds of the paired difference in the fraction of errors strictly below theta, with the
    same two-level bootstrap as ``seeded_difference`` (pointwise intervals; every theta uses
    the same resamples).

    Args:
      errors_a, errors_b: (S, B) errors in degrees, as in ``seeded_difference``.
      thresholds_deg: (T,) increasing thresholds in degrees; default 0, 1, ..., 180.
      groups: (B,) each image's group, as in ``seeded_difference``.
    Returns:
      ``{"theta_deg", "difference", "low", "high"}``: lists of T floats, and ``"per_seed"``:
      S lists of T floats.
    """
    a, b = _seeded_arrays(errors_a, errors_b)
    theta = (np.arange(181, dtype=np.float64) if thresholds_deg is None
             else np.asarray(thresholds_deg, np.float64).ravel())
    if theta.size == 0 or not np.all(np.isfinite(theta)) or np.any(np.diff(theta) <= 0):
        raise ValueError("thresholds_deg must be a non-empty increasing list of finite degrees")
    s_count, n = a.shape
    bins = theta.size + 1
    # err < theta[k] exactly when k >= searchsorted(theta, err, "right"), so the count below
    # theta[k] is a cumulative sum of bin counts: one bincount per resample, not T compares.
    offsets = np.arange(s_count)[:, None] * bins
    index_a = np.searchsorted(theta, a, side="right")
    index_b = np.searchsorted(theta, b, side="right")

    def curves(rows, cols):  # (S, T) per-seed difference of the resampled images' curves
        counts = [np.bincount((index[rows, cols] + offsets).ravel(),
                              minlength=s_count * bins).reshape(s_count, bins)
                  for index in (index_a, index_b)]
        return np.cumsum(counts[0] - counts[1], axis=1)[:, :-1] / cols.size

    per_seed = curves(np.arange(s_count)[:, None], np.arange(n)[None, :])
    low, high = _two_level(lambda r, c: curves(r, c).mean(axis=0), a.shape, groups=groups,
                           level=level, num_resamples=num_resamples, seed=seed)
    return {"theta_deg": theta.tolist(), "difference": per_seed.mean(axis=0).tolist(),
            "low": low.tolist(), "high": high.tolist(), "per_seed": per_seed.tolist()}


def _seeded_rates(name: str, hits: ArrayLike, counts: ArrayLike) -> tuple[np.ndarray, ...]:
    h, c = np.asarray(hits, np.float64), np.asarray(counts, np.float64)
    if h.ndim != 2 or h.shape != c.shape:
        raise ValueError(f"{name}: hits and counts must be (S, B) arrays of one shape; got "
                         f"{h.shape} and {c.shape}")
    if not (np.all(np.isfinite(c)) and np.all((0 <= h) & (h <= c))):
        raise ValueError(f"{name}: need 0 <= hits <= counts, finite")
    return h, c


def _pooled(h: np.ndarray, c: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(S',) each drawn seed's rate sum(hits) / sum(counts) over the drawn images."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return h[rows, cols].sum(-1) / c[rows, cols].sum(-1)


def seeded_rate_difference(hits_a: ArrayLike, counts_a: ArrayLike, hits_b: ArrayLike,
                           counts_b: ArrayLike, *, groups: ArrayLike | None = None,
                           level: float = 0.95, num_resamples: int = 2000, seed: int = 0
                           ) -> dict[str, Any]:
    """A pooled rate (e.g. PCK: hits over counted points of all images) of A minus B over
    several training seeds, with ``seeded_difference``'s two-level bootstrap.

    Args:
      hits_a, counts_a, hits_b, counts_b: (S, B): row s is the run with seed s, column i
        the same test image everywhere.
      groups: (B,) each image's object: whole objects are resampled.
    Returns:
      {"difference" (mean over seeds of each seed's difference), "low", "high",
      "per_seed", "seed_sd", "a", "b" (each setting's mean rate over seeds)}.
    """
    ha, ca = _seeded_rates("a", hits_a, counts_a)
    hb, cb = _seeded_rates("b", hits_b, counts_b)
    if ha.shape != hb.shape:
        raise ValueError(f"a and b must hold the same seeds and images; got {ha.shape} and "
                         f"{hb.shape}")
    rows, cols = np.arange(ha.shape[0])[:, None], np.arange(ha.shape[1])[None, :]
    rate_a, rate_b = _pooled(ha, ca, rows, cols), _pooled(hb, cb, rows, cols)
    low, high = _two_level(
        lambda r, c: np.mean(_pooled(ha, ca, r, c) - _pooled(hb, cb, r, c)), ha.shape,
        groups=groups, level=level, num_resamples=num_resamples, seed=seed)
    return {**_over_seeds("difference", rate_a - rate_b, float(low), float(high)),
            "a": float(rate_a.mean()), "b": float(rate_b.mean())}


def _two_split_interval(value, s_count: int, ids_shifted: np.ndarray | None, n_shifted: int,
                        ids_base: np.ndarray | None, n_base: int, *, level: float,
                        num_resamples: int, seed: int) -> tuple[float, float]:
    """Percentile interval of ``value(rows (S, 1), cols_shifted (1, L), cols_base (1, L'))``
    when seeds and, independently, the shifted and the base images (whole groups where
    grouped) are resampled; NaN where a grouped set holds one group."""
    if _one_group(ids_shifted, ids_base):
        return _UNDEFINED
    draw_s, draw_b = _column_sampler(n_shifted, ids_shifted), _column_sampler(n_base, ids_base)
    rng = np.random.default_rng(seed)
    draws = [value(rng.integers(0, s_count, s_count)[:, None], draw_s(rng), draw_b(rng))
             for _ in range(num_resamples)]
    tail = (1.0 - level) / 2.0
    low, high = np.nanquantile(draws, [tail, 1.0 - tail])
    return float(low), float(high)


def seeded_rate_ratio(shifted_hits: ArrayLike, shifted_counts: ArrayLike, base_hits: ArrayLike,
                      base_counts: ArrayLike, *, groups_shifted: ArrayLike | None = None,
                      groups_base: ArrayLike | None = None, level: float = 0.95,
                      num_resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The fraction of its base rate one setting keeps on a shifted test set, over seeds.

    Per seed, ratio = pooled rate on the shifted images / pooled rate on the base images.
    Each resample draws seeds, and independently the shifted and the base images (whole
    objects where grouped), since the two sets differ.

    Args:
      shifted_hits, shifted_counts: (S, B_shifted); base_hits, base_counts: (S, B_base).
    Returns:
      {"value" (mean over seeds), "low", "high", "per_seed", "seed_sd"}.
    """
    sh, sc = _seeded_rates("shifted", shifted_hits, shifted_counts)
    bh, bc = _seeded_rates("base", base_hits, base_counts)
    if sh.shape[0] != bh.shape[0]:
        raise ValueError(f"shifted and base must hold the same seeds; got {sh.shape[0]} and "
                         f"{bh.shape[0]}")

    def ratio(r, cs, cb):
        return _pooled(sh, sc, r, cs) / _pooled(bh, bc, r, cb)

    ids_s = _group_ids("groups_shifted", groups_shifted, sh.shape[1])
    ids_b = _group_ids("groups_base", groups_base, bh.shape[1])
    per_seed = ratio(np.arange(sh.shape[0])[:, None], np.arange(sh.shape[1])[None, :],
                     np.arange(bh.shape[1])[None, :])
    low, high = _two_split_interval(lambda r, cs, cb: np.mean(ratio(r, cs, cb)), sh.shape[0],
                                    ids_s, sh.shape[1], ids_b, bh.shape[1], level=level,
                                    num_resamples=num_resamples, seed=seed)
    return _over_seeds("value", per_seed, low, high)


def seeded_rate_ratio_difference(shifted: tuple[ArrayLike, ...], base: tuple[ArrayLike, ...],
                                 *, groups_shifted: ArrayLike | None = None,
                                 groups_base: ArrayLike | None = None, level: float = 0.95,
                                 num_resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """How much more of its base rate A keeps on a shifted test set than B, over seeds: the
    mean over seeds of ``seeded_rate_ratio``'s per-seed ratio of A minus that of B, with the
    same resampling (both settings on the same draws).

    Args:
      shifted, base: (hits_a, counts_a, hits_b, counts_b), each (S, B_shifted) or (S, B_base).
    Returns:
      {"difference", "low", "high", "per_seed", "seed_sd", "a", "b" (mean ratios)}.
    """
    sa, sca = _seeded_rates("shifted a", shifted[0], shifted[1])
    sb, scb = _seeded_rates("shifted b", shifted[2], shifted[3])
    ba, bca = _seeded_rates("base a", base[0], base[1])
    bb, bcb = _seeded_rates("base b", base[2], base[3])
    if not sa.shape == sb.shape or not ba.shape == bb.shape or sa.shape[0] != ba.shape[0]:
        raise ValueError("shifted and base must hold the same seeds, a and b the same images")

    def ratios(r, cs, cb):
        return (_pooled(sa, sca, r, cs) / _pooled(ba, bca, r, cb),
                _pooled(sb, scb, r, cs) / _pooled(bb, bcb, r, cb))

    def difference(r, cs, cb):
        a, b = ratios(r, cs, cb)
        return np.mean(a - b)

    ids_s = _group_ids("groups_shifted", groups_shifted, sa.shape[1])
    ids_b = _group_ids("groups_base", groups_base, ba.shape[1])
    ra, rb = ratios(np.arange(sa.shape[0])[:, None], np.arange(sa.shape[1])[None, :],
                    np.arange(ba.shape[1])[None, :])
    low, high = _two_split_interval(difference, sa.shape[0], ids_s, sa.shape[1], ids_b,
                                    ba.shape[1], level=level, num_resamples=num_resamples,
                                    seed=seed)
    return {**_over_seeds("difference", ra - rb, low, high),
            "a": float(ra.mean()), "b": float(rb.mean())}


def _over_seeds(name: str, per_seed: np.ndarray, low: float, high: float) -> dict[str, Any]:
    """{name: mean over seeds, "low", "high", "per_seed", "seed_sd" (ddof 1; 0 for one)}."""
    return {name: float(per_seed.mean()), "low": low, "high": high,
            "per_seed": [float(v) for v in per_seed],
            "seed_sd": float(per_seed.std(ddof=1)) if len(per_seed) > 1 else 0.0}


def format_differences_table(reference: str,
                             differences_by_name: dict[str, dict[str, dict[str, float]]]) -> str:
    """Markdown table of ``paired_difference`` outputs (each name minus ``reference``)."""
    header = f"| name minus {reference} | MedErr (deg) [95% interval] | Acc_pi/6 [95% interval] |"
    lines = [header, "|---|---:|---:|"]
    for name, d in differences_by_name.items():
        m, a = d["med_err"], d["acc_pi_6"]
        lines.append(f"| {name} | {m['difference']:+.2f} [{m['low']:+.2f}, {m['high']:+.2f}] "
                     f"| {a['difference']:+.3f} [{a['low']:+.3f}, {a['high']:+.3f}] |")
    return "\n".join(lines)
