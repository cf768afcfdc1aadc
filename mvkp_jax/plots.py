"""Pictures people would rather look at than read: curves, map overlays, prediction grids.

Every function writes one PNG and returns its path. Matplotlib runs on the Agg backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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


def plot_acc_curves(curves: Mapping[str, Mapping[str, Sequence[float]]], path: str | Path,
                    *, title: str = "Accuracy vs threshold") -> Path:
    """Acc_theta curves: ``{name: {"theta_deg": [...], "acc": [...]}}``."""
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for name, curve in curves.items():
        ax.plot(curve["theta_deg"], curve["acc"], label=name)
    for deg, label in ((30, r"$\pi/6$"), (22.5, r"$\pi/8$"), (15, r"$\pi/12$")):
        ax.axvline(deg, color="0.8", lw=0.8, zorder=0)
        ax.text(deg, 0.02, label, fontsize=7, ha="center", color="0.4")
    ax.set(xlabel="threshold theta (degrees)", ylabel="Acc_theta", xlim=(0, 90), ylim=(0, 1),
           title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_metric_vs(xs: Sequence[float], series: Mapping[str, Sequence[float]],
                   path: str | Path, *, xlabel: str, title: str) -> Path:
    """Metrics against a swept value (e.g. MedErr and Acc_pi/6 against m), one axis each."""
    fig, axes = plt.subplots(1, len(series), figsize=(4 * len(series), 3.2), squeeze=False)
    for ax, (name, ys) in zip(axes.flat, series.items()):
        ax.plot(xs, ys, "o-")
        ax.set(xlabel=xlabel, ylabel=name, title=name)
        ax.set_xticks(list(xs))
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_correspondence(query_image: np.ndarray, maps: np.ndarray,
                        template_images: Sequence[np.ndarray],
                        template_points: Sequence[np.ndarray], keypoint_ids: Sequence[int],
                        path: str | Path, *, keypoint_names: Sequence[str] | None = None
                        ) -> Path:
    """The paper's Figure 2a: template views on top with one keypoint marked, and below each the
    correspondence map of that keypoint in that view drawn over the query image.

    Args:
      query_image: (H, W, 3).
      maps: (m, K, h, w) correspondence maps of the query for the K selected keypoints.
      template_images: m images (H, W, 3); template_points: m arrays (N, 2) in pixels.
      keypoint_ids: the K keypoint indices into template_points.
    """
    m, k = len(template_images), len(keypoint_ids)
    fig, axes = plt.subplots(k + 1, m + 1, figsize=(1.9 * (m + 1), 1.9 * (k + 1)),
                             squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    h, w = np.asarray(query_image).shape[:2]
    for v in range(m):
        axes[0, v + 1].imshow(_as_uint8(template_images[v]))
        axes[0, v + 1].set_title(f"view {v + 1}", fontsize=8)
    for r, kp in enumerate(keypoint_ids):
        name = keypoint_names[kp] if keypoint_names is not None else f"kp {kp}"
        axes[r + 1, 0].imshow(_as_uint8(query_image))
        axes[r + 1, 0].set_title(name, fontsize=7)
        colour = plt.get_cmap("tab10")(r % 10)
        for v in range(m):
            pt = np.asarray(template_points[v])[kp]
            axes[0, v + 1].scatter([pt[0] - 0.5], [pt[1] - 0.5], s=18, color=colour)
            ax = axes[r + 1, v + 1]
            ax.imshow(_as_uint8(query_image))
            heat = np.asarray(maps[v, r], np.float64)
            heat = heat / max(heat.max(), 1e-12)
            ax.imshow(heat, cmap="jet", alpha=0.55, extent=(-0.5, w - 0.5, h - 0.5, -0.5),
                      interpolation="bilinear")
    return _save(fig, path)


def plot_predictions(images: Sequence[np.ndarray], pred: np.ndarray, true: np.ndarray,
                     errors: np.ndarray, path: str | Path, *, ncols: int = 6) -> Path:
    """A grid of test images titled with predicted / true (azimuth, elevation, tilt) and error."""
    titles = [f"pred {p[0]:.0f},{p[1]:.0f},{p[2]:.0f}\ntrue {t[0]:.0f},{t[1]:.0f},{t[2]:.0f}"
              f"\nerr {e:.1f}" for p, t, e in zip(pred, true, errors)]
    return image_grid(images, path, titles=titles, ncols=ncols)
