"""Plot helpers: the top view, what they draw, deterministic PNG bytes."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from locbench.report import plots


def axes():
    figure = Figure(figsize=(3, 3), dpi=plots.DPI)
    FigureCanvasAgg(figure)
    return figure, figure.add_subplot()


def test_top_view_is_the_ground_plane_whatever_the_up_axis():
    rng = np.random.default_rng(0)
    # A walk spread over x and z at a constant height y = 1.6: up is y here.
    centres = np.column_stack([rng.uniform(-30, 30, 50), np.full(50, 1.6), rng.uniform(-5, 5, 50)])
    view = plots.top_view(centres)
    assert np.allclose(view.axes @ view.axes.T, np.eye(2))
    assert np.allclose(view.axes[:, 1], 0, atol=1e-9)  # no component along up
    projected = view.project(centres)
    i, j = 3, 17  # distances in the plane are kept
    assert np.isclose(
        np.linalg.norm(projected[i] - projected[j]), np.linalg.norm(centres[i] - centres[j])
    )
    assert np.all(view.axes[np.arange(2), np.argmax(np.abs(view.axes), axis=1)] > 0)


def test_plot_trajectory_skips_and_counts_failures():
    figure, ax = axes()
    gt = np.column_stack([np.arange(5.0), np.zeros(5), np.arange(5.0) ** 2 / 4])
    est = gt + 0.1
    est[[1, 3]] = np.nan
    failed = plots.plot_trajectory(ax, gt, est, plots.top_view(gt), "posenet")
    assert failed == 2
    labels = [line.get_label() for line in ax.lines]
    assert "ground truth" in labels and "posenet (2 of 5 not localized)" in labels
    markers = next(line for line in ax.lines if line.get_label().startswith("posenet"))
    assert np.isnan(markers.get_xdata()).sum() == 2  # failures are not drawn


def test_error_cdf_ends_at_the_localized_fraction():
    figure, ax = axes()
    errors = np.array([0.5, np.inf, 0.1, 2.0, np.inf])
    plots.plot_error_cdf(ax, errors, "x")
    (line,) = ax.lines
    x, y = line.get_xdata(), line.get_ydata()
    assert np.all(np.diff(y) >= 0) and np.all(np.diff(x) >= 0)
    assert y[-1] == 3 / 5 and y[0] == 0
    assert list(x[1:]) == [0.1, 0.5, 2.0]


def test_figures_render_to_identical_png_bytes():
    gt = np.column_stack([np.linspace(0, 10, 20), np.sin(np.linspace(0, 3, 20)), np.zeros(20)])
    est = gt + 0.3
    est[4] = np.nan
    view = plots.top_view(gt)

    def render() -> tuple[bytes, bytes]:
        trajectory = plots.trajectory_figure(
            "t", gt, [plots.TrajectoryEstimate("a", est, plots.localizer_color(0))], view
        )
        translation_m, rotation_deg = np.array([0.0, 0.2, np.inf]), np.array([1.0, 3.0, np.inf])
        curves = [plots.ErrorCurves("a", [translation_m], [rotation_deg], "red")]
        cdf = plots.error_cdf_figure("c", curves, thresholds=[(0.25, 2.0)])
        return plots.figure_png(trajectory), plots.figure_png(cdf)

    first, second = render(), render()
    assert first == second
    assert all(png.startswith(b"\x89PNG") and b"Software" not in png for png in first)


def test_huge_but_finite_estimates_render_instead_of_overflowing():
    # Agg cannot rasterize a line to 1e300 m (OverflowError): such an estimate is drawn
    # on a box far outside the view and counted as outside it; errors of 1e300 sit on
    # the CDF's log axis.
    gt = np.random.default_rng(0).normal(size=(20, 3))
    est = gt.copy()
    est[3] = 1e300
    view = plots.top_view(gt)
    figure = plots.trajectory_figure("wild", gt, [plots.TrajectoryEstimate("a", est, "C0")], view)
    assert plots.figure_png(figure).startswith(b"\x89PNG")
    legend = [t.get_text() for t in figure.axes[0].get_legend().get_texts()]
    assert "1 outside the view" in legend
    errors = np.abs(est - gt).max(axis=1)  # 1e300 (a norm would square it to inf)
    curves = [plots.ErrorCurves("a", [errors], [np.r_[errors[:-1], 1e300]], "C0")]
    figure = plots.error_cdf_figure("wild", curves, thresholds=[(0.25, 2.0)])
    assert plots.figure_png(figure).startswith(b"\x89PNG")
