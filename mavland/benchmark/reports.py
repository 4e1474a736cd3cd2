"""The benchmark's reports from its cells: summary.json, the Markdown table and the charts (`mavland.benchmark`)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from mavkit.atomic import atomic_write_text
from mavland.benchmark.cells import SCHEMA, machine_info
from mavland.metrics import SUCCESS_RADIUS_M
from mavland.task import LAND_ALTITUDE_M

# --------------------------------------------------------------------------- reports
_TABLE_KEYS = ("episodes", "successes", "success_rate", "success_ci95", "touchdown_error_m", "time_to_land_s",
               "marker_loss_count", "outcomes", "detector_loss_events", "failsafe_count")


def write_reports(out_dir: str | Path) -> dict[str, Any]:
    """summary.json, results.md and the PNGs from every cell JSON in out_dir/cells."""
    out = Path(out_dir)
    cells = []
    for p in sorted((out / "cells").glob("*.json")):
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{p}: not a benchmark cell ({exc}); rerun that cell or remove the file") from None
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            continue
        cells.append({
            "controller": doc["controller"]["label"],
            "suite": doc["suite"]["name"],
            "via": doc.get("via", "inprocess"),
            "file": f"cells/{p.name}",
            **{k: doc["summary"][k] for k in _TABLE_KEYS},
        })
    summary = {"schema": SCHEMA, "cells": cells, "machine": machine_info()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    atomic_write_text(out / "results.md", render_table(summary))
    if cells:
        plot_charts(summary, out)
    return summary


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.1f}"


def _cm(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.1f}"


def _s(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def _n(x: int | None) -> str:
    return "–" if x is None else str(int(x))


TABLE_HEADER = ("| controller | suite | episodes | success % | 95% CI % | touchdown error mean / median / p95 cm "
                "| time to land s | marker lost | left cube | detector losses | failsafes |")


def table_row(c: dict[str, Any]) -> str:
    lo, hi = c["success_ci95"]
    te = c["touchdown_error_m"]
    return (f"| {c['controller']} | {c['suite']} | {c['episodes']} | {_pct(c['success_rate'])} "
            f"| {_pct(lo)}–{_pct(hi)} | {_cm(te['mean'])} / {_cm(te['median'])} / {_cm(te['p95'])} "
            f"| {_s(c['time_to_land_s']['mean'])} | {_n(c['marker_loss_count'])} | {_n(c['outcomes'].get('left_cube'))} "
            f"| {_n(c['detector_loss_events'])} | {_n(c['failsafe_count'])} |")


def render_table(summary: dict[str, Any]) -> str:
    """The Markdown table: one row per cell, rendered from summary.json values only."""
    cells = sorted(summary["cells"], key=lambda c: (_suite_order(c["suite"]), c["controller"]))
    lines = [TABLE_HEADER, _sep()]
    lines += [table_row(c) for c in cells]
    notes = (f"\nSuccess: landed (CG <= {LAND_ALTITUDE_M:g} m) within {SUCCESS_RADIUS_M:g} m of the marker centre; CI: Wilson 95%. "
             "Touchdown error and time to land over landed episodes. Marker lost / left cube: env outcomes. "
             "Detector losses: the baseline's TRACK -> HOLD transitions; failsafes: episodes in which it aborted "
             "(– = the controller does not report them).\n")
    return "\n".join(lines) + "\n" + notes


def _sep() -> str:
    return "|" + "---|" * (TABLE_HEADER.count("|") - 1)


def plot_charts(summary: dict[str, Any], out_dir: str | Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    cells = summary["cells"]
    suites = sorted({c["suite"] for c in cells}, key=_suite_order)
    ctrls = sorted({c["controller"] for c in cells})
    by = {(c["controller"], c["suite"]): c for c in cells}
    width = 0.8 / max(1, len(ctrls))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(suites) * max(1, len(ctrls)) / 2 + 3), 4.2))
    x = np.arange(len(suites))
    for j, ctl in enumerate(ctrls):
        rates, lo, hi = [], [], []
        for s in suites:
            c = by.get((ctl, s))
            r = c["success_rate"] if c else float("nan")
            rates.append(100 * r if r is not None else float("nan"))
            lo.append(100 * (r - c["success_ci95"][0]) if c and r is not None else 0.0)
            hi.append(100 * (c["success_ci95"][1] - r) if c and r is not None else 0.0)
        ax.bar(x + (j - (len(ctrls) - 1) / 2) * width, rates, width, yerr=[lo, hi], capsize=3, label=ctl)
    ax.set_ylim(0, 105)
    p1 = _finish_chart(plt, fig, ax, suites, "success % (Wilson 95%)", "Landing success by suite", "lower left",
                       out / "success_by_suite.png")

    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(suites) * max(1, len(ctrls)) / 2 + 3), 4.2))
    for j, ctl in enumerate(ctrls):
        data, pos = [], []
        for i, s in enumerate(suites):
            c = by.get((ctl, s))
            if not c:
                continue
            errs = _touchdown_errors(out / c["file"])
            if errs:
                data.append([100 * e for e in errs])
                pos.append(i + (j - (len(ctrls) - 1) / 2) * width)
        if data:
            bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, showfliers=True)
            col = plt.rcParams["axes.prop_cycle"].by_key()["color"][j % 10]
            for b in bp["boxes"]:
                b.set_facecolor(col)
                b.set_alpha(0.6)
            ax.plot([], [], "s", color=col, label=ctl)
    ax.axhline(100 * SUCCESS_RADIUS_M, color="k", ls="--", lw=0.8, label="success radius")
    p2 = _finish_chart(plt, fig, ax, suites, "touchdown error, cm (landed episodes)", "Touchdown error by suite",
                       "upper left", out / "touchdown_error.png")
    p3 = _scatter_chart(out, ctrls, suites, by)
    return [p1, p2] + ([p3] if p3 else [])


def _scatter_chart(out: Path, ctrls: list[str], suites: list[str], by: dict) -> Path | None:
    """touchdown_scatter.png: one panel per controller x suite whose episodes carry touchdown offsets (cells from
    before they were recorded are left out); None when no cell has any."""
    from mavland.landing_plots import panel_for, plot_touchdown_scatter

    panels = []
    for ctl in ctrls:
        for s in suites:
            c = by.get((ctl, s))
            recs = _episodes(out / c["file"]) if c else []
            if any("touchdown_offset_ne_m" in r for r in recs):
                panels.append(panel_for(f"{ctl} · {s}", recs))
    if not panels:
        return None
    return plot_touchdown_scatter(panels, out / "touchdown_scatter.png", columns=min(len(suites), 4) if len(suites) > 1 else 3)


def _finish_chart(plt, fig, ax, suites: list[str], ylabel: str, title: str, legend_loc: str, path: Path) -> Path:
    """Suite ticks, labels, legend; saved at 110 dpi and closed."""
    ax.set_xticks(range(len(suites)))
    ax.set_xticklabels(suites)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, loc=legend_loc)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_ORDER = ("paper", "randomized", "wind", "image", "latency", "marker")


def _suite_order(name: str) -> tuple[int, str]:
    return (_ORDER.index(name) if name in _ORDER else len(_ORDER), name)


def _episodes(path: Path) -> list[dict[str, Any]]:
    """A cell's episode records ([] when the cell cannot be read)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    return list(doc.get("episodes_detail", []))


def _touchdown_errors(path: Path) -> list[float]:
    return [r["touchdown_error_m"] for r in _episodes(path)
            if r.get("outcome") == "landed" and r.get("touchdown_error_m") is not None
            and math.isfinite(r["touchdown_error_m"])]
