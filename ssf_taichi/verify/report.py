"""Report writer of the verification run: report.md, report.json and log-log plots.

Contract: `loglog_plot(path, series, xlabel, ylabel, title, vlines=None)` draws one PNG with a
line per entry of `series` (label -> (x list, y list)); non-positive or missing points are
dropped (log axes), labels ending in `dashed_suffix` are dashed. Returns the file name (str,
relative to the plots folder). `write_report(out_dir, report)` writes report.json (everything,
JSON-clean) and report.md (header, headline, one section per case: reference, knob, tables,
plots, notes). Plots use matplotlib's Agg canvas directly (no pyplot, headless-safe).
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..io.output import _clean

FIGSIZE = (6.8, 4.4)
DPI = 110


def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def loglog_plot(path, series: dict, xlabel: str, ylabel: str, title: str, vlines: dict | None = None,
                dashed_suffix: str | None = None, logx: bool = True, logy: bool = True,
                hlines: dict | None = None) -> str:
    """Log-log line plot; vlines / hlines: label -> x / y of a dotted marker line."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = _figure()
    colours = {}
    for k, (label, (x, y)) in enumerate(series.items()):
        x = np.asarray([np.nan if v is None else v for v in x], float)
        y = np.asarray([np.nan if v is None else v for v in y], float)
        ok = np.isfinite(x) & np.isfinite(y)
        if logx:
            ok &= x > 0
        if logy:
            ok &= y > 0
        if not ok.any():
            continue
        dashed = dashed_suffix is not None and label.endswith(dashed_suffix)
        base = label[: -len(dashed_suffix)].strip() if dashed else label
        kw = dict(marker="o", markersize=3, linewidth=1.2, label=label)
        if base in colours:
            kw["color"] = colours[base]
        if dashed:
            kw.update(linestyle="--", alpha=0.7, marker="x")
        line, = ax.plot(x[ok], y[ok], **kw)
        colours.setdefault(base, line.get_color())
    for label, xv in (vlines or {}).items():
        if xv is not None and math.isfinite(xv) and (xv > 0 or not logx):
            ax.axvline(xv, color="0.3", linestyle=":", linewidth=1.0)
            ax.annotate(label, (xv, 0.98), xycoords=("data", "axes fraction"), rotation=90,
                        fontsize="x-small", va="top", ha="right", color="0.25")
    for label, yv in (hlines or {}).items():
        if yv is not None and math.isfinite(yv) and (yv > 0 or not logy):
            ax.axhline(yv, color="0.3", linestyle=":", linewidth=1.0)
            ax.annotate(label, (0.02, yv), xycoords=("axes fraction", "data"), fontsize="x-small",
                        va="bottom", ha="left", color="0.25")
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize="medium")
    ax.grid(True, which="both", alpha=0.25)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path.name


def _cell(c) -> str:
    return str(c).replace("|", "\\|")


def _md_table(t: dict) -> list[str]:
    lines = [f"**{t['title']}**", "", "| " + " | ".join(_cell(c) for c in t["columns"]) + " |",
             "|" + "|".join("---" for _ in t["columns"]) + "|"]
    for row in t["rows"]:
        lines.append("| " + " | ".join(_cell(c) for c in row) + " |")
    lines.append("")
    return lines


def _headline_lines(report: dict) -> list[str]:
    from .common import fmt
    lines = []
    for item in report.get("headline", []):
        lines.append(f"- {item['text']}" + (f" (`{item['key']}` = {fmt(item['value'], 4)})"
                                              if item.get("key") else ""))
    return lines


def write_report(out_dir, report: dict) -> dict:
    """Write report.json and report.md under out_dir; returns {'md': path, 'json': path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js = out / "report.json"
    tmp = js.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_clean(report), indent=1))
    os.replace(tmp, js)
    m = report["meta"]
    L = [f"# ssf_taichi verification report ({m.get('level', 'quick' if m['quick'] else 'full')})", "",
         f"Generated {m['date']} by `{m['command']}` in {m['total_time_s']:.1f} s "
         f"(machine: {m['machine']}; arch {m['arch']}; Taichi {m['taichi']}).", "",
         "**Timing.** Every wall time in this report counts DEM stepping (and module updates) "
         "only. JIT compilation is excluded: each simulation is warmed up first "
         "(`Simulation.warmup()`, plus one guard check where guards are timed), and `ti.sync()` "
         "runs before the clock stops. Where a run is repeated, the best of the repeats is "
         f"given ({m['repeats']} repeats here, state restored between them). Compare wall times "
         "within this report; they are not portable between machines.", ""]
    if report.get("headline"):
        L += ["## Headline numbers", ""] + _headline_lines(report) + [""]
    L += ["## Cases", ""]
    for name, c in report["cases"].items():
        L.append(f"- [{c.get('title', name)}](#{name}) : {c['status']} ({c.get('time_s', 0):.1f} s)")
    L.append("")
    for name, c in report["cases"].items():
        L += [f"<a id=\"{name}\"></a>", f"## {c.get('title', name)}", ""]
        if c["status"] != "ok":
            L += [f"**Status: {c['status']}** - {c.get('error', '')}", ""]
            if c["status"] == "skipped":
                continue
        if c.get("reference"):
            L += [f"**Reference.** {c['reference']}", ""]
        if c.get("knob"):
            L += [f"**Accuracy knob.** {c['knob']}", ""]
        for t in c.get("tables", []):
            L += _md_table(t)
        for p in c.get("plots", []):
            L += [f"![{p}](plots/{p})", ""]
        if c.get("notes"):
            L += ["Notes:", ""] + [f"- {n}" for n in c["notes"]] + [""]
    md = out / "report.md"
    md.write_text("\n".join(L))
    return dict(md=str(md), json=str(js))
