"""Plots: trajectory top views and error CDFs.

The helpers ``plot_trajectory`` and ``plot_error_cdf`` draw into an ``ax`` they are
given; ``trajectory_figure`` / ``error_cdf_figure`` compose figures and
``figure_png`` turns one into PNG bytes. Figures are ``matplotlib.figure.Figure``
objects on the Agg canvas, never pyplot's global state, and PNGs are written with
a fixed dpi and without the ``Software`` tag so re-rendering is byte-identical.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 100
GROUND_TRUTH_COLOR = "0.35"
# Fixed colours by column position, so a localizer keeps its colour across a run's plots.
PALETTE = (
    "#1f77b4",
    "#d62728",
    "#2ca02c",
    "#ff7f0e",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#7f7f7f",
)


def localizer_color(index: int) -> str:
    """The colour of the localizer in column ``index``."""
    return PALETTE[index % len(PALETTE)]


@dataclass(frozen=True)
class TopView:
    """An orthographic top view: the plane of the two largest principal axes.

    Attributes:
        origin: (3,) world point at the view's origin (metres).
        axes: (2, 3) orthonormal world directions of the view's x and y axes.
    """

    origin: np.ndarray
    axes: np.ndarray

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> view coordinates (N, 2), metres; NaN rows stay NaN."""
        return (np.asarray(points_world, dtype=np.float64).reshape(-1, 3) - self.origin) @ (
            self.axes.T
        )


def top_view(centres_world: np.ndarray) -> TopView:
    """The top view of a scene from its ground-truth camera centres (N, 3), metres.

    Any dataset's world frame works: the view plane is spanned by the two largest
    principal axes of the centres, so a walk on the ground is seen from above
    whichever axis is "up". Each axis's sign is fixed (largest component
    positive) so the view does not flip between renders.
    """
    centres = np.asarray(centres_world, dtype=np.float64).reshape(-1, 3)
    centres = centres[np.all(np.isfinite(centres), axis=1)]
    if len(centres) == 0:
        return TopView(np.zeros(3), np.eye(3)[:2])
    origin = centres.mean(axis=0)
    _, _, vt = np.linalg.svd(centres - origin, full_matrices=True)
    axes = vt[:2].copy()
    for axis in axes:
        if axis[np.argmax(np.abs(axis))] < 0:
            axis *= -1
    return TopView(origin, axes)


def plot_trajectory(
    ax: Axes,
    gt_centres: np.ndarray,
    est_centres: np.ndarray,
    view: TopView,
    label: str,
    *,
    color: str = PALETTE[0],
    draw_ground_truth: bool = True,
) -> int:
    """Draw a ground-truth trajectory and its estimate in a top view.

    Args:
        ax: the axes to draw into.
        gt_centres: (N, 3) ground-truth camera centres in world coordinates (m), in
            frame order.
        est_centres: (N, 3) estimated centres; NaN rows are failures, not drawn but
            counted in the legend entry.
        view: the projection (``top_view`` of the scene's ground truth).
        label: legend name of the estimate.
        color: colour of the estimate.
        draw_ground_truth: also draw the ground truth (off when several estimates
            share one axes).
    Returns:
        The number of failed (undrawn) frames.
    """
    gt = view.project(gt_centres)
    est = view.project(est_centres)
    failed = int(np.sum(~np.all(np.isfinite(est), axis=1)))
    # A wild estimate (1e300 m is finite) is drawn on a box far outside any view of the
    # ground truth: its line still leaves the view towards it, and Agg, which cannot
    # rasterize a path that long, does not overflow.
    low, high = _limits(gt)
    middle, reach = (low + high) / 2, 1e3 * (high - low)
    est = np.clip(est, middle - reach, middle + reach)
    if draw_ground_truth:
        ax.plot(gt[:, 0], gt[:, 1], "-", color=GROUND_TRUTH_COLOR, lw=1.5, label="ground truth")
    suffix = f" ({failed} of {len(est)} not localized)" if failed else ""
    # NaN rows break the line, so a failure leaves a gap instead of a jump.
    ax.plot(est[:, 0], est[:, 1], "-", color=color, lw=0.6, alpha=0.6)
    ax.plot(est[:, 0], est[:, 1], "o", color=color, ms=2.5, label=f"{label}{suffix}")
    return failed


def plot_error_cdf(
    ax: Axes, errors: np.ndarray, label: str, *, color: str = PALETTE[0], **style
) -> None:
    """Draw the cumulative fraction of queries with an error at most x.

    Args:
        ax: the axes to draw into (a log x axis suits errors spanning decades).
        errors: (N,) per-query errors over all queries; non-finite values are
            failures: they count in N but are never reached, so the curve ends at
            the fraction that was localized (pass rotation failures as inf, not
            as the 180° sentinel, for the same reading).
        label: legend name.
        color: line colour; further keyword arguments go to ``ax.step``.
    """
    errors = np.asarray(errors, dtype=np.float64).reshape(-1)
    if len(errors) == 0:
        return
    finite = np.sort(errors[np.isfinite(errors)])
    fractions = np.arange(1, len(finite) + 1) / len(errors)
    # Start the curve at 0 just left of the smallest error so the first step is visible.
    start = finite[:1] if len(finite) else np.array([1.0])
    x = np.concatenate([start, finite])
    y = np.concatenate([[0.0], fractions])
    ax.step(x, y, where="post", color=color, label=label, **style)


def _limits(points: np.ndarray, margin: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    finite = points[np.all(np.isfinite(points), axis=1)]
    if len(finite) == 0:
        return np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    low, high = finite.min(axis=0), finite.max(axis=0)
    # A window fitted to the points per axis (at least 15% of the longer extent, so
    # a straight walk keeps some height); figures size panels to its aspect.
    extent = high - low
    half = (0.5 + margin) * np.maximum(extent, max(0.15 * float(np.max(extent)), 1.0))
    middle = (low + high) / 2
    return middle - half, middle + half


@dataclass(frozen=True)
class TrajectoryEstimate:
    """One localizer's estimate of a test sequence.

    Attributes:
        label: legend / panel title, e.g. ``posenet (seed 0)``.
        centres: (N, 3) estimated centres in world coordinates (m), NaN for failures.
        color: the localizer's colour.
    """

    label: str
    centres: np.ndarray
    color: str


def trajectory_figure(
    title: str,
    gt_centres: np.ndarray,
    estimates: Sequence[TrajectoryEstimate],
    view: TopView,
    *,
    columns: int = 3,
    unit: str = "m",
) -> Figure:
    """One panel per localizer: its estimate over the ground truth, in a shared top view;
    ``unit``: the axes' length unit (``m``, or ``u``: model units).

    The view is framed on the ground truth (plus a margin); estimates outside it
    are clipped and counted in the panel's legend, so one wild estimate does not
    shrink the trajectory to a dot.
    """
    gt = view.project(gt_centres)
    low, high = _limits(gt)
    aspect = float((high[1] - low[1]) / (high[0] - low[0]))  # height / width of the window
    n = max(len(estimates), 1)
    # An elongated walk (a street) gets full-width panels stacked in one column.
    panel_width = 4.4 if aspect >= 0.5 else 9.0
    columns = min(columns, n) if aspect >= 0.5 else 1
    panel_height = min(max(panel_width * aspect, 1.4), 5.5) + 1.0  # + title and labels
    rows = -(-n // columns)
    width, height = panel_width * columns, panel_height * rows + 0.5
    figure = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(figure)
    # Fixed margins in inches rather than tight_layout: as legible, several times faster.
    axes = figure.subplots(
        rows,
        columns,
        squeeze=False,
        gridspec_kw={
            "left": 0.75 / width,
            "right": 1 - 0.15 / width,
            "bottom": 0.55 / height,
            "top": 1 - 0.75 / height,
            "wspace": 0.3,
            "hspace": 0.9 / panel_height,
        },
    )
    for ax in axes.flat[len(estimates) :]:
        ax.set_axis_off()
    for ax, estimate in zip(axes.flat, estimates, strict=False):
        plot_trajectory(ax, gt_centres, estimate.centres, view, "estimate", color=estimate.color)
        est = view.project(estimate.centres)
        shown = np.all(np.isfinite(est), axis=1)
        outside = int(np.sum(shown & np.any((est < low) | (est > high), axis=1)))
        if outside:
            ax.plot([], [], " ", label=f"{outside} outside the view")
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(estimate.label, fontsize=10)
        ax.set_xlabel(f"principal axis 1 ({unit})", fontsize=8)
        ax.set_ylabel(f"principal axis 2 ({unit})", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    figure.suptitle(title, fontsize=11)
    return figure


@dataclass(frozen=True)
class ErrorCurves:
    """One localizer's per-query errors for a scene, one array per seed.

    Attributes:
        label: legend name.
        translation_m: per seed, (N,) translation errors (inf for failures).
        rotation_deg: per seed, (N,) rotation errors (inf for failures).
        color: the localizer's colour.
    """

    label: str
    translation_m: Sequence[np.ndarray]
    rotation_deg: Sequence[np.ndarray]
    color: str


def error_cdf_figure(
    title: str,
    curves: Sequence[ErrorCurves],
    *,
    thresholds: Sequence[tuple[float, float]] = (),
    unit: str = "m",
) -> Figure:
    """Translation and rotation error CDFs of every localizer of a scene, side by side.

    With several seeds each seed is one curve in the localizer's colour. Dotted
    vertical lines mark the recall thresholds. ``unit``: the translation axis's length
    unit (``m``, or ``u``: model units).
    """
    figure = Figure(figsize=(10, 4.2), dpi=DPI)
    FigureCanvasAgg(figure)
    ax_t, ax_r = figure.subplots(
        1, 2, gridspec_kw={"left": 0.07, "right": 0.98, "bottom": 0.12, "top": 0.88, "wspace": 0.22}
    )
    panels: Mapping[Axes, tuple[str, int]] = {
        ax_t: (f"translation error ({unit})", 0),
        ax_r: ("rotation error (°)", 1),
    }
    for ax, which in ((ax_t, "translation_m"), (ax_r, "rotation_deg")):
        all_series = [np.asarray(s, dtype=np.float64) for c in curves for s in getattr(c, which)]
        positive = np.concatenate([s[np.isfinite(s) & (s > 0)] for s in all_series] or [[]])
        # Errors span decades: log x. An exact 0 cannot sit on a log axis, so it is
        # drawn a decade below the smallest positive error (near the left end),
        # apart from every real error, instead of vanishing.
        floor = float(positive.min()) / 10 if len(positive) else None
        for curve in curves:
            series = getattr(curve, which)
            for i, errors in enumerate(series):
                label = None
                if i == 0:
                    label = (
                        f"{curve.label} ({len(series)} seeds)" if len(series) > 1 else curve.label
                    )
                errors = np.asarray(errors, dtype=np.float64)
                if floor is not None:
                    errors = np.where(np.isfinite(errors), np.maximum(errors, floor), errors)
                plot_error_cdf(ax, errors, label, color=curve.color, lw=1.2)
        if floor is not None:
            ax.set_xscale("log")
            ax.set_xlim(left=floor / 2)
            if any(np.any(s == 0) for s in all_series):
                ax.annotate(
                    f"errors of exactly 0 drawn at {floor:.2g}",
                    (0.99, 0.02),
                    xycoords="axes fraction",
                    ha="right",
                    fontsize=7,
                    color="0.4",
                )
    for ax, (xlabel, which) in panels.items():
        for threshold in dict.fromkeys(t[which] for t in thresholds):
            ax.axvline(threshold, color="0.6", lw=0.8, ls=":")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of queries")
        ax.grid(True, which="major", lw=0.3, alpha=0.5)
    if curves:
        ax_t.legend(loc="upper left", fontsize=8)
    figure.suptitle(title, fontsize=11)
    return figure


def figure_png(figure: Figure) -> bytes:
    """PNG bytes of a figure at a fixed dpi, without metadata that changes between renders."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    return buffer.getvalue()
