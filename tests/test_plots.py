"""Report pictures: what each figure shows, read back from the matplotlib figure itself."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.container import ErrorbarContainer

from mvkp_jax import calibration, plots


@pytest.fixture
def figures(monkeypatch):
    """Keeps each figure that a plot function saves, after saving it."""
    saved = []
    real_save = plots._save

    def keep(fig, path):
        saved.append(fig)
        fig.savefig(path)
        return path

    monkeypatch.setattr(plots, "_save", keep)
    yield saved
    for fig in saved:
        plt.close(fig)
    assert real_save is not None


def test_acc_theta_curve_runs_to_180(figures, tmp_path):
    curve = {"theta_deg": list(range(181)), "acc": list(np.linspace(0, 1, 181))}
    plots.plot_acc_curves({"run": curve}, tmp_path / "acc.png")
    assert figures[0].axes[0].get_xlim() == (0.0, 180.0)


def test_views_plot_has_the_interval_error_bars(figures, tmp_path):
    plots.plot_metric_vs([1, 3], {"MedErr": [20.0, 10.0]}, tmp_path / "v.png", xlabel="m",
                         title="t", intervals={"MedErr": [(15.0, 26.0), None]})
    (bars,) = [c for c in figures[0].axes[0].containers if isinstance(c, ErrorbarContainer)]
    segments = bars.lines[2][0].get_segments()
    np.testing.assert_allclose([s[:, 1] for s in segments], [[15, 26], [10, 10]])


def test_correspondence_maps_share_one_scale_with_a_colour_bar_and_the_true_keypoint(
        figures, tmp_path):
    rng = np.random.default_rng(0)
    maps = rng.uniform(size=(2, 2, 6, 6))
    maps[1, 1] *= 5  # one map much stronger: the others must not be stretched to it
    plots.plot_correspondence(np.zeros((24, 24, 3)), maps, [np.zeros((24, 24, 3))] * 2,
                              [np.full((4, 2), 5.0)] * 2, [0, 3], tmp_path / "c.png",
                              true_points=[np.array([10.5, 4.5]), None])
    fig = figures[0]
    heat = [im for ax in fig.axes for im in ax.images if im.get_cmap().name == "jet"]
    assert len(heat) == 4
    assert {im.get_clim() for im in heat} == {(maps.min(), maps.max())}
    assert any(ax.get_label() == "<colorbar>" for ax in fig.axes)
    crosses = [c for ax in fig.axes for c in ax.collections
               if np.allclose(c.get_offsets(), [[10.0, 4.0]])]
    assert len(crosses) == 3  # the query and its two views, row of the visible keypoint


def test_predictions_grid_shows_the_best_and_the_worst(figures, tmp_path):
    errors = np.array([50.0, 3.0, 170.0, 20.0, 90.0, 1.0, 120.0])
    angles = np.zeros((7, 3))
    plots.plot_best_and_worst(np.zeros((7, 8, 8, 3)), angles, angles, errors,
                              tmp_path / "p.png", k=3)
    titles = [ax.get_title().split("\n")[0] for ax in figures[0].axes]
    assert titles == ["error 1.0\u00b0", "error 3.0\u00b0", "error 20.0\u00b0",
                      "error 170.0\u00b0", "error 120.0\u00b0", "error 90.0\u00b0"]


def test_reliability_diagram_draws_every_non_empty_bin(figures, tmp_path):
    conf = np.array([0.05, 0.15, 0.15, 0.95])
    correct = np.array([0, 1, 0, 1], bool)
    plots.plot_reliability(calibration.reliability_table(conf, correct),
                           calibration.accuracy_vs_coverage(conf, correct), tmp_path / "r.png",
                           ece=0.1)
    bars = figures[0].axes[0].patches
    np.testing.assert_allclose(sorted(b.get_height() for b in bars), [0.0, 0.5, 1.0])
