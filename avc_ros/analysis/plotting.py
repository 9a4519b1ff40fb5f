"""PNG figures mirroring the chapter's Fig. 1 and Fig. 4 (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import LogFormatterSciNotation  # noqa: E402

from ..bag.errors import writing  # noqa: E402


def _subplots(*grid, figsize, **kwargs):
    """(figure, axes) as ``pyplot.subplots`` makes them, on an Agg canvas: pyplot (its import, its figure
    manager) is not needed for a file."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(*grid, **kwargs)


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


class _PlainLogFormatter(LogFormatterSciNotation):
    """The log axis's labels (10⁻⁵, 2×10⁻¹) as plain text with Unicode superscripts: the same ticks labelled
    as matplotlib's own, without mathtext (whose parser costs 0.1-0.2 s in a fresh process)."""

    def __call__(self, x, pos=None):
        label = super().__call__(x, pos)
        if not (label.startswith("$\\mathdefault{") and label.endswith("}$")):
            return label
        text = label[len("$\\mathdefault{") : -2].replace("\\times", "×")
        base, sep, exponent = text.partition("^{")
        base = base.replace("-", "−")
        return base + exponent.rstrip("}").translate(_SUPERSCRIPT) if sep else base


def _plain_log_labels(axis) -> None:
    """Both formatters of a log-scaled ``axis`` replaced by :class:`_PlainLogFormatter` (same settings)."""
    for get, put in ((axis.get_major_formatter, axis.set_major_formatter),
                     (axis.get_minor_formatter, axis.set_minor_formatter)):  # fmt: skip
        f = get()
        put(_PlainLogFormatter(f._base, labelOnlyBase=f.labelOnlyBase, minor_thresholds=f.minor_thresholds,
                               linthresh=f._linthresh))  # fmt: skip


def _save(fig, path: Path) -> None:
    """Write the PNG; a full disk is an OutputError naming ``path``."""
    with writing(path):
        fig.savefig(path, dpi=DPI)


DPI = 110


def decimate(t: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to what a line of ``columns`` pixel columns can show (M4: first, min, max, last).

    The span of ``t`` (sorted) is cut into ``columns`` equal bins; each bin keeps its first and last samples
    and those at its minimum and maximum, in time order, so the drawn line has the same extent in every
    column as the full series (extrema are kept). The first sample of each run of NaN is kept, so that the
    line breaks where the data do. Series of at most 4 samples per column are returned as they are.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    n = len(t)
    if columns < 1 or n <= 4 * columns or not t[-1] > t[0]:
        return t, y
    bins = np.minimum(((t - t[0]) * (columns / (t[-1] - t[0]))).astype(np.int64), columns - 1)
    starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
    ends = np.r_[starts[1:], n] - 1
    nan = np.isnan(y)
    finite = np.where(nan, np.inf, y)  # NaN never wins a minimum (nor, below, a maximum)
    order = np.lexsort((finite, bins))  # by bin, then by value: a bin's first is its minimum
    lo = order[starts]
    order = np.lexsort((np.where(nan, -np.inf, y), bins))
    hi = order[ends]
    breaks = np.flatnonzero(nan & ~np.r_[False, nan[:-1]])
    keep = np.unique(np.concatenate([starts, ends, lo, hi, breaks]))
    return t[keep], y[keep]


def _columns(ax) -> int:
    """Width of the axes in pixels (the layout is fixed before anything is drawn)."""
    return max(1, int(np.ceil(ax.get_position().width * ax.figure.get_figwidth() * DPI)))


def _plot(ax, t, y, *args, **kwargs):
    """``ax.plot`` of a series decimated to the axes' pixel columns (:func:`decimate`)."""
    td, yd = decimate(t, y, _columns(ax))
    return ax.plot(td, yd, *args, **kwargs)


def figure4(series: dict, path: Path, omega: float, amplitude: float, title: str = "") -> Path:
    """Fig. 4's panels: x1 with L*, x2, u, omega_e, F0_e, and f with f_e."""
    t = series["t"]
    fig, axes = _subplots(3, 2, figsize=(11, 8.5), sharex="col")
    # a fixed layout (tight_layout renders the figure once more to measure it), known before plotting
    fig.subplots_adjust(left=0.07, right=0.985, bottom=0.06, top=0.94, wspace=0.2, hspace=0.1)
    ax = axes[0, 0]
    _plot(ax, t, series["x1"] * 1e3, label="x₁")
    _plot(ax, t, series["reference"] * 1e3, "--", label="L*")
    ax.set_ylabel("primary position [mm]")
    ax.legend(loc="lower right")
    ax = axes[1, 0]
    _plot(ax, t, series["x2"] * 1e3, color="C2")
    ax.set_ylabel("absorber position x₂ [mm]")
    ax = axes[2, 0]
    _plot(ax, t, series["u"], color="C3")
    ax.set_ylabel("control force u [N]")
    ax.set_xlabel("t [s]")

    # identification panels: the first second, where it happens
    sel = t <= min(t[-1], 1.0)
    ax = axes[0, 1]
    _plot(ax, t[sel], series["omega_e"][sel], label="ωₑ")
    ax.axhline(omega, color="k", lw=0.8, ls=":", label="ω")
    ax.set_ylabel("frequency [rad/s]")
    ax.set_ylim(0, 2 * max(omega, 1e-9))
    ax.legend(loc="lower right")
    ax = axes[1, 1]
    _plot(ax, t[sel], series["amplitude_e"][sel], label="F₀ₑ")
    ax.axhline(amplitude, color="k", lw=0.8, ls=":", label="F₀")
    ax.set_ylabel("amplitude [N]")
    ax.set_ylim(0, 2 * max(amplitude, 1e-9))
    ax.legend(loc="lower right")
    ax = axes[2, 1]
    _plot(ax, t[sel], series["f"][sel], label="f")
    _plot(ax, t[sel], series["f_e"][sel], "--", label="fₑ (used by the controller)")
    ax.set_ylabel("disturbance [N]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="lower right", fontsize=8)
    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.suptitle(title or "Active vibration control with on-line algebraic identification (Fig. 4)")
    _save(fig, path)
    return path


def identification_error(series: dict, path: Path, omega: float, amplitude: float, start_time: float = 0.0) -> Path:
    """Relative errors of omega_e and F0_e on a log scale over the first second."""
    t = series["t"]
    sel = (t > start_time) & (t <= start_time + 1.0)
    fig, ax = _subplots(figsize=(7, 4))
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.13, top=0.96)
    floor = 1e-16
    ax.set_yscale("log")
    _plain_log_labels(ax.yaxis)
    _plot(ax, t[sel] - start_time, np.abs(series["omega_e"][sel] - omega) / omega + floor, label="ωₑ")
    if amplitude > 0:
        _plot(ax, t[sel] - start_time, np.abs(series["amplitude_e"][sel] - amplitude) / amplitude + floor,
              label="F₀ₑ")  # fmt: skip
    ax.set_xlabel("time since the identifier started [s]")
    ax.set_ylabel("relative error")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    _save(fig, path)
    return path


def figure1(t, theta, det, true, path: Path) -> Path:
    """Fig. 1: running estimates of m, c, k and den = det A(t)."""
    theta = np.asarray(theta)
    fig, axes = _subplots(4, 1, figsize=(7, 9), sharex=True)
    for i, (name, unit) in enumerate((("m", "kg"), ("c", "N s/m"), ("k", "N/m"))):
        ax = axes[i]
        ax.plot(t, theta[:, i], label=f"${name}_e$")
        ax.axhline(true[i], color="k", lw=0.8, ls=":", label=f"${name}$")
        ax.set_ylim(0, 2 * true[i] if true[i] > 0 else 1)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.legend(loc="lower right")
    ax = axes[3]
    ax.plot(t, det, color="C3")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylabel("den = det A(t)")
    ax.set_xlabel("t [s]")
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle("Algebraic identification of m, c, k (Fig. 1)")
    fig.tight_layout()
    _save(fig, path)
    return path


def latency_histogram(latency_s: np.ndarray, path: Path, at_plant: bool = False) -> Path:
    """Histogram of the state-to-command latency (ms) with its percentiles: the plant's own measurement
    (``at_plant``) or, for a bag without it, as seen by the recorder."""
    ms = np.asarray(latency_s) * 1e3
    fig, ax = _subplots(figsize=(7, 4))
    positive = ms[ms > 0]
    if len(positive) > 1 and positive.max() > positive.min():
        # log bins: the body (sub-ms) and the rare long stalls both stay visible
        ax.hist(positive, bins=np.geomspace(positive.min(), positive.max(), 100), color="C0", histtype="stepfilled")
        ax.set_xscale("log")
        _plain_log_labels(ax.xaxis)
        if len(positive) < len(ms):
            ax.set_title(f"{len(ms) - len(positive)} samples <= 0 ms (command logged before its state) not shown")
    else:
        ax.hist(ms, bins=100, color="C0", histtype="stepfilled")
    for q, style in ((50, "-"), (99, "--")):
        v = np.percentile(ms, q)
        ax.axvline(v, color="k", ls=style, lw=0.8, label=f"p{q} = {v:.3f} ms")
    ax.axvline(ms.max(), color="C3", ls=":", lw=0.8, label=f"max = {ms.max():.3f} ms")
    ax.set_yscale("log")
    _plain_log_labels(ax.yaxis)
    where = "plant (state published -> command received)" if at_plant else "recorder"
    ax.set_xlabel(f"state -> command latency at the {where} [ms]")
    ax.set_ylabel("samples")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.13, top=0.92)
    _save(fig, path)
    return path
