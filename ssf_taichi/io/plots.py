"""Static diagnostic plots written as PNG files (matplotlib, Agg canvas).

Contract
--------
Each function draws one figure, writes it to ``path`` (parent folders created) and
returns the path as ``pathlib.Path``.  Figures are built on
``matplotlib.figure.Figure`` with an explicit ``FigureCanvasAgg``: pyplot and the
global backend are never touched, so this is safe headless and in threads.

* ``plot_series(path, x, ys, xlabel, ylabel, title, hline=None)``: one line per
  entry of ``ys`` (label -> array of the same length as ``x``), e.g. mixing entropy
  vs drum rotations with a dashed reference at S = 0.9, temperatures vs time (s),
  water totals vs time.
* ``plot_profiles(path, centres, profiles, xlabel, ylabel, title)``: profiles over
  bin centres (e.g. axial concentration vs axial position, m), lines with markers.

Units are whatever the caller's labels say; nothing is rescaled here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FIGSIZE = (6.4, 4.0)  # in
DPI = 120


def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path


def _lines(ax, x, ys: dict, marker=None):
    x = np.asarray(x, float)
    for label, y in ys.items():
        y = np.asarray(y, float)
        if y.shape != x.shape:
            raise ValueError(f"series {label!r} has shape {y.shape}, x has {x.shape}")
        ax.plot(x, y, label=str(label), marker=marker, markersize=3)


def _finish(ax, xlabel, ylabel, title):
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)


def plot_series(path, x, ys: dict, xlabel: str, ylabel: str, title: str,
                hline: float | None = None, hline_label: str | None = None) -> Path:
    """Line plot of several series over a common ``x`` (shape (n,)).

    ys: label -> array (n,).  hline: optional y value drawn as a dashed grey line
    (labelled ``hline_label`` if given).
    """
    fig, ax = _figure()
    if hline is not None:
        ax.axhline(float(hline), color="0.4", linestyle="--", linewidth=1.0,
                   label=hline_label, zorder=0)
    _lines(ax, x, ys)
    _finish(ax, xlabel, ylabel, title)
    return _save(fig, path)


def plot_profiles(path, centres, profiles: dict, xlabel: str, ylabel: str,
                  title: str) -> Path:
    """Profiles over bin ``centres`` (shape (nbins,)); profiles: label -> (nbins,)."""
    fig, ax = _figure()
    _lines(ax, centres, profiles, marker="o")
    _finish(ax, xlabel, ylabel, title)
    return _save(fig, path)
