"""Pictures people would rather look at than read: curves, map overlays, prediction grids.

Every function writes one PNG and returns its path. Matplotlib runs on the Agg backend.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _as_uint8(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = (np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)
    return image


def image_grid(images: Sequence[np.ndarray], path: str | Path, *,
               titles: Sequence[str] | None = None, ncols: int = 8,
               points: Sequence[np.ndarray | None] | None = None,
               visible: Sequence[np.ndarray | None] | None = None,
               suptitle: str | None = None) -> Path:
    """A contact sheet of (H, W, 3) images, optionally with (N, 2) keypoints drawn on them.

    Visible keypoints are drawn as filled dots, invisible ones as hollow circles; colours follow
    the keypoint index so the same keypoint has the same colour in every image.
    """
    n = len(images)
    if n == 0:
        raise ValueError("image_grid needs at least one image")
    ncols = min(ncols, n)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(1.8 * ncols, 1.9 * nrows), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for i, ax in enumerate(axes.flat):
        ax.axis("off")
        if i >= n:
            continue
        ax.imshow(_as_uint8(images[i]))
        if titles is not None:
            ax.set_title(titles[i], fontsize=7)
        if points is not None and points[i] is not None:
            pts = np.asarray(points[i])
            vis = (np.ones(len(pts), bool) if visible is None or visible[i] is None
                   else np.asarray(visible[i], bool))
            colours = [cmap(k % 20) for k in range(len(pts))]
            # Keypoints are pixel-edge coordinates (centre of pixel i at i + 0.5); imshow puts
            # the centre of pixel i at i, hence the -0.5.
            ax.scatter(pts[vis, 0] - 0.5, pts[vis, 1] - 0.5, s=9,
                       c=[colours[k] for k in np.flatnonzero(vis)], linewidths=0)
            ax.scatter(pts[~vis, 0] - 0.5, pts[~vis, 1] - 0.5, s=9, facecolors="none",
                       edgecolors=[colours[k] for k in np.flatnonzero(~vis)], linewidths=0.6)
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    return _save(fig, path)


def _mark_thresholds(ax) -> None:
    """Grey vertical lines at the paper's three thresholds, labelled near the axis bottom."""
    for deg, label in ((30, r"$\pi/6$"), (22.5, r"$\pi/8$"), (15, r"$\pi/12$")):
        ax.axvline(deg, color="0.8", lw=0.8, zorder=0)
        ax.text(deg + 1, 0.03, label, fontsize=7, rotation=90, ha="left", color="0.4",
                transform=ax.get_xaxis_transform())


def plot_acc_curves(curves: Mapping[str, Mapping[str, Sequence[float]]], path: str | Path,
                    *, title: str = "Accuracy vs threshold") -> Path:
    """Acc_theta curves: ``{name: {"theta_deg": [...], "acc": [...]}}``."""
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for name, curve in curves.items():
        ax.plot(curve["theta_deg"], curve["acc"], label=name)
    _mark_thresholds(ax)
    # To 180 degrees: front/back flips show as a late step near 180.
    ax.set(xlabel="threshold theta (degrees)", ylabel="Acc_theta", xlim=(0, 180), ylim=(0, 1),
           title=title)
    ax.set_xticks(range(0, 181, 30))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_azimuth_offsets(offsets: Mapping[str, Sequence[float]], path: str | Path, *,
                         title: str = "Azimuth offset, predicted minus true") -> Path:
    """Histograms of signed azimuth offsets in degrees, ``{split: (B,) offsets}``, each
    normalised to its split's image count so that splits of any size compare; quarter-turn
    and half-turn confusions show as peaks at +-90 and +-180."""
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    bins = np.arange(-180.0, 180.1, 7.5)
    for name, values in offsets.items():
        values = np.asarray(values, dtype=np.float64)
        ax.hist(values, bins=bins, weights=np.full(values.size, 1.0 / max(values.size, 1)),
                histtype="step", lw=1.3, label=f"{name} (n={values.size})")
    for deg in (-90, 90):
        ax.axvline(deg, color="0.8", lw=0.8, zorder=0)
    ax.set(xlabel="azimuth offset (degrees)", ylabel="fraction of images", xlim=(-180, 180),
           title=title)
    ax.set_yscale("log")
    ax.set_xticks(range(-180, 181, 45))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_metric_vs(xs: Sequence[float], series: Mapping[str, Sequence[float]],
                   path: str | Path, *, xlabel: str, title: str,
                   intervals: Mapping[str, Sequence[Sequence[float] | None]] | None = None
                   ) -> Path:
    """Metrics against a swept value (e.g. MedErr and Acc_pi/6 against m), one axis each.

    ``intervals`` maps a series name to one (low, high) per x (or None where unknown), drawn
    as error bars (e.g. 95% bootstrap intervals).
    """
    return plot_lines_vs(xs, {name: {name: ys} for name, ys in series.items()}, path,
                         xlabel=xlabel, title=title,
                         intervals={name: {name: b} for name, b in (intervals or {}).items()})


def plot_lines_vs(xs: Sequence[float], panels: Mapping[str, Mapping[str, Sequence[float]]],
                  path: str | Path, *, xlabel: str, title: str,
                  intervals: Mapping[str, Mapping[str, Sequence[Sequence[float] | None]]]
                  | None = None) -> Path:
    """Several lines per axis against a swept value: ``panels[metric][line] = ys`` (e.g.
    method and baseline MedErr against the number of pose labels), one axis per metric,
    with a legend where an axis has more than one line.

    ``intervals[metric][line]`` gives one (low, high) per x (or None), drawn as error bars.
    """
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.2), squeeze=False,
                             layout="constrained")  # no axis label runs into its neighbour
    for ax, (metric, lines) in zip(axes.flat, panels.items()):
        for line, ys in lines.items():
            ys = np.asarray(ys, np.float64)
            bounds = (intervals or {}).get(metric, {}).get(line)
            if bounds is not None:
                lo = np.array([y if b is None else b[0] for y, b in zip(ys, bounds)], np.float64)
                hi = np.array([y if b is None else b[1] for y, b in zip(ys, bounds)], np.float64)
                ax.errorbar(xs, ys, yerr=[ys - lo, hi - ys], fmt="o-", capsize=3, label=line)
            else:
                ax.plot(xs, ys, "o-", label=line)
        ax.set(xlabel=xlabel, ylabel=metric, title=metric)
        ax.set_xticks(list(xs))
        ax.grid(alpha=0.3)
        if len(lines) > 1:
            ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_curve_differences(differences: Mapping[str, Mapping[str, Sequence[float]]],
                           path: str | Path, *, title: str) -> Path:
    """Acc_theta of one model minus another along the curve, each with its interval band:
    ``{name: {"theta_deg", "difference", "low", "high"}}`` (``seeded_curve_difference``)."""
    fig, ax = plt.subplots(figsize=(5.5, 3.6), layout="constrained")
    for name, d in differences.items():
        (line,) = ax.plot(d["theta_deg"], d["difference"], label=name)
        ax.fill_between(d["theta_deg"], d["low"], d["high"], color=line.get_color(), alpha=0.2,
                        linewidth=0)
    ax.axhline(0.0, color="0.3", lw=0.8)
    _mark_thresholds(ax)
    ax.set(xlabel="threshold theta (degrees)", ylabel="difference in Acc_theta", xlim=(0, 180),
           title=title)
    ax.set_xticks(range(0, 181, 30))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_correspondence(query_image: np.ndarray, maps: np.ndarray,
                        template_images: Sequence[np.ndarray],
                        template_points: Sequence[np.ndarray], keypoint_ids: Sequence[int],
                        path: str | Path, *, keypoint_names: Sequence[str] | None = None,
                        true_points: Sequence[np.ndarray | None] | None = None) -> Path:
    """The paper's Figure 2a: template views on top with one keypoint marked, and below each the
    correspondence map of that keypoint in that view drawn over the query image.

    All maps of the figure share one colour scale (the range of their values), shown by the
    colour bar, so views and keypoints compare directly.

    Args:
      query_image: (H, W, 3).
      maps: (m, K, h, w) correspondence maps of the query for the K selected keypoints.
      template_images: m images (H, W, 3); template_points: m arrays (N, 2) in pixels.
      keypoint_ids: the K keypoint indices into template_points.
      true_points: K (2,) pixel positions of the keypoints in the query (None where not
        visible), marked with a white cross.
    """
    m, k = len(template_images), len(keypoint_ids)
    fig, axes = plt.subplots(k + 1, m + 1, figsize=(1.9 * (m + 1) + 0.6, 1.9 * (k + 1)),
                             squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    h, w = np.asarray(query_image).shape[:2]
    maps = np.asarray(maps, np.float64)
    vmin, vmax = float(maps.min()), float(maps.max())
    if vmax <= vmin:
        vmax = vmin + 1e-12
    heat_artist = None
    for v in range(m):
        axes[0, v + 1].imshow(_as_uint8(template_images[v]))
        axes[0, v + 1].set_title(f"view {v + 1}", fontsize=8)
    axes[0, 0].text(0.5, 0.5, "template views\n(keypoint marked)", ha="center", va="center",
                    fontsize=7, transform=axes[0, 0].transAxes)
    for r, kp in enumerate(keypoint_ids):
        name = keypoint_names[kp] if keypoint_names is not None else f"kp {kp}"
        axes[r + 1, 0].imshow(_as_uint8(query_image))
        axes[r + 1, 0].set_title(name, fontsize=7)
        colour = plt.get_cmap("tab10")(r % 10)
        true = None if true_points is None else true_points[r]
        for v in range(m):
            pt = np.asarray(template_points[v])[kp]
            axes[0, v + 1].scatter([pt[0] - 0.5], [pt[1] - 0.5], s=18, color=colour)
            ax = axes[r + 1, v + 1]
            ax.imshow(_as_uint8(query_image))
            heat_artist = ax.imshow(maps[v, r], cmap="jet", alpha=0.55, vmin=vmin, vmax=vmax,
                                    extent=(-0.5, w - 0.5, h - 0.5, -0.5),
                                    interpolation="bilinear")
        for ax in axes[r + 1]:
            if true is not None:
                ax.scatter([true[0] - 0.5], [true[1] - 0.5], marker="x", s=30, c="white",
                           linewidths=1.5)
    if heat_artist is not None:
        bar = fig.colorbar(heat_artist, ax=axes[1:, 1:].ravel().tolist(), shrink=0.8,
                           pad=0.02)
        bar.set_label("correspondence (shared scale)", fontsize=7)
        bar.ax.tick_params(labelsize=6)
    fig.text(0.01, 0.01, "x: true keypoint in the query", fontsize=7)
    return _save(fig, path)


def plot_predictions(images: Sequence[np.ndarray], pred: np.ndarray, true: np.ndarray,
                     errors: np.ndarray, path: str | Path, *, ncols: int = 6) -> Path:
    """A grid of test images titled with predicted / true (azimuth, elevation, tilt) and error."""
    titles = [f"pred {p[0]:.0f},{p[1]:.0f},{p[2]:.0f}\ntrue {t[0]:.0f},{t[1]:.0f},{t[2]:.0f}"
              f"\nerr {e:.1f}" for p, t, e in zip(pred, true, errors)]
    return image_grid(images, path, titles=titles, ncols=ncols)


def plot_best_and_worst(images: Sequence[np.ndarray], pred: np.ndarray, true: np.ndarray,
                        errors: np.ndarray, path: str | Path, *, k: int = 6) -> Path:
    """The ``k`` best (smallest error) and ``k`` worst test predictions, one row each.

    Each title gives the geodesic error and the predicted / true (azimuth, elevation, tilt)
    in degrees. With fewer than 2k images, every image is shown once, best first.
    """
    errors = np.asarray(errors, np.float64)
    order = np.argsort(errors, kind="stable")
    k = max(1, min(k, len(order)))
    best = order[:k]
    worst = order[::-1][:min(k, len(order) - k)]
    rows = [("best", best)] + ([("worst", worst)] if len(worst) else [])
    fig, axes = plt.subplots(len(rows), k, figsize=(2.3 * k, 2.8 * len(rows)), squeeze=False)
    for r, (label, idx) in enumerate(rows):
        for c, ax in enumerate(axes[r]):
            ax.axis("off")
            if c >= len(idx):
                continue
            i = idx[c]
            p, t = np.asarray(pred[i]), np.asarray(true[i])
            ax.imshow(_as_uint8(images[i]))
            ax.set_title(f"error {errors[i]:.1f}\u00b0\npred {p[0]:.0f}/{p[1]:.0f}/{p[2]:.0f}"
                         f"\ntrue {t[0]:.0f}/{t[1]:.0f}/{t[2]:.0f}", fontsize=8)
        axes[r, 0].text(-0.08, 0.5, label, rotation=90, ha="right", va="center",
                        fontsize=10, weight="bold", transform=axes[r, 0].transAxes)
    fig.suptitle("test predictions, azimuth/elevation/tilt in degrees", fontsize=9)
    return _save(fig, path)


def plot_reliability(table: Mapping[str, np.ndarray], coverage: Mapping[str, Sequence[float]],
                     path: str | Path, *, ece: float, calibrated: bool = True) -> Path:
    """Reliability diagram (accuracy per confidence bin vs the diagonal) beside accuracy vs
    coverage (Acc_pi/6 of the most confident share of the images).

    ``table`` is ``calibration.reliability_table`` output, ``coverage`` is
    ``calibration.accuracy_vs_coverage`` output.
    """
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(8, 3.6))
    edges = np.asarray(table["edges"])
    centres = (edges[:-1] + edges[1:]) / 2
    keep = np.asarray(table["count"]) > 0
    ax1.bar(centres[keep], np.asarray(table["accuracy"])[keep], width=np.diff(edges)[keep],
            edgecolor="k", alpha=0.7, label="accuracy")
    ax1.plot(np.asarray(table["confidence"])[keep], np.asarray(table["accuracy"])[keep], "o",
             color="C3", ms=3, label="mean confidence")
    for x, y, n in zip(centres[keep], np.asarray(table["accuracy"])[keep],
                       np.asarray(table["count"])[keep]):
        ax1.text(x, min(y + 0.02, 0.95), str(int(n)), ha="center", fontsize=6)
    ax1.plot([0, 1], [0, 1], "--", color="0.5", lw=1)
    kind = "calibrated" if calibrated else "raw, uncalibrated"
    ax1.set(xlim=(0, 1), ylim=(0, 1), xlabel=f"confidence ({kind})",
            ylabel="fraction with error < pi/6", title=f"reliability (ECE {ece:.3f})")
    ax1.legend(fontsize=7, loc="upper left")
    ax2.plot(100 * np.asarray(coverage["coverage"]), coverage["accuracy"], "o-", ms=3)
    ax2.axhline(coverage["accuracy"][-1], color="0.6", lw=0.8, ls="--", label="all images")
    ax2.set(xlim=(0, 100), ylim=(0, 1), xlabel="coverage: most confident x% of images",
            ylabel="Acc_pi/6", title="accuracy vs coverage")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    return _save(fig, path)
