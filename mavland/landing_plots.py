"""Where the episodes touched down: a top-view scatter over the marker with CEP50 and CEP95 circles.

`benchmark` draws one panel per controller x suite (`touchdown_scatter.png` beside its other charts), `eval
--plot FILE.png` one panel for its episodes. The offsets are each episode record's `touchdown_offset_ne_m`
(north, east of the vehicle's CG from the marker centre at touchdown, metres), written for every episode that
touched down (`outcome == "landed"`), inside the success radius or not.

CEP (circular error probable) here is about the marker, the aim point: CEP50 and CEP95 are the median and the
95th percentile of the touchdowns' distances from it, computed by `mavland.metrics.describe`, so they are the
touchdown-error median and p95 of the benchmark's tables, drawn as circles. Episodes that never touched down
(marker lost, left the cube, timeout) have no touchdown and are counted in the panel's note only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from mavland.metrics import SUCCESS_RADIUS_M, describe

__all__ = ["Panel", "touchdown_offsets", "cep_m", "panel_for", "plot_touchdown_scatter"]


class Panel(NamedTuple):
    title: str
    offsets_ne_m: list[tuple[float, float]]  # one per touchdown
    episodes: int  # all episodes of the cell (touchdowns or not)


def touchdown_offsets(records: Iterable[Mapping[str, Any]]) -> list[tuple[float, float]]:
    """(north, east) of every record that touched down and carries its offset."""
    out = []
    for r in records:
        off = r.get("touchdown_offset_ne_m")
        if r.get("outcome") == "landed" and off is not None and all(math.isfinite(float(v)) for v in off):
            out.append((float(off[0]), float(off[1])))
    return out


def cep_m(offsets_ne_m: Sequence[tuple[float, float]]) -> tuple[float | None, float | None]:
    """(CEP50, CEP95) in metres about the marker centre; (None, None) without touchdowns."""
    d = describe(math.hypot(n, e) for n, e in offsets_ne_m)
    return d["median"], d["p95"]


def panel_for(title: str, records: Sequence[Mapping[str, Any]]) -> Panel:
    return Panel(title, touchdown_offsets(records), len(records))


def plot_touchdown_scatter(panels: Sequence[Panel], out_png: str | Path, columns: int | None = None,
                           title: str = "Touchdowns over the marker") -> Path:
    """One top-view panel per entry (east right, north up, centimetres): touchdowns inside the success radius as
    dots, outside as crosses, the CEP50 / CEP95 circles and the success radius when it fits the view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not panels:
        raise ValueError("no panels to draw")
    cols = columns or min(len(panels), 3)
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    r_ok = 100 * SUCCESS_RADIUS_M
    for ax, p in zip(axes.flat, panels, strict=False):
        pts = [(100 * e, 100 * n) for n, e in p.offsets_ne_m]  # x east, y north, cm
        c50, c95 = cep_m(p.offsets_ne_m)
        reach = max([math.hypot(x, y) for x, y in pts] + [3.0])
        lim = 1.15 * max(reach, 1.4 * (100 * c95 if c95 else 0.0))
        inside = [(x, y) for x, y in pts if math.hypot(x, y) <= r_ok]
        outside = [(x, y) for x, y in pts if math.hypot(x, y) > r_ok]
        if inside:
            ax.scatter(*zip(*inside), s=9, alpha=0.55, color="tab:blue", lw=0, label="touchdown")
        if outside:
            ax.scatter(*zip(*outside), s=22, marker="x", color="tab:red", label=f"outside {r_ok:.0f} cm")
        for r, style, name in ((c50, "-", "CEP50"), (c95, "--", "CEP95")):
            if r is not None:
                ax.add_patch(plt.Circle((0, 0), 100 * r, fill=False, ls=style, lw=1.3, color="tab:orange",
                                        label=f"{name} {100 * r:.1f} cm"))
        if r_ok <= lim:
            ax.add_patch(plt.Circle((0, 0), r_ok, fill=False, ls=":", color="tab:green", label=f"{r_ok:.0f} cm success"))
        ax.plot(0, 0, "k+", ms=10, mew=1.2)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("east of marker centre, cm")
        ax.set_ylabel("north, cm")
        missed = p.episodes - len(pts)
        ax.set_title(f"{p.title}\n{len(pts)} touchdowns of {p.episodes}" + (f" ({missed} none)" if missed else ""),
                     fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(out_png)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
