"""One flight as a picture (`mavland replay --plot OUT.png RUN.rrd`): a top view of the path over the marker
with the touchdown, the altitude, the velocity setpoints and the distance to the marker against sim time.

Reads only what the recording holds (`mavland.companion.recording.read_recording`): the vehicle's north / east
/ altitude scalars, the setpoints, the horizontal error and the flight summary (its marker position, touchdown
offset and outcome). A recording without the position scalars (made before they were logged) is refused with
a ValueError naming what is missing.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["plot_flight", "REQUIRED"]

REQUIRED = ("/vehicle/north_m", "/vehicle/east_m", "/vehicle/altitude_m")


def plot_flight(rec, out_png: str | Path, marker_size_m: float = 0.5) -> dict:
    """Draw `rec` (a `Recording`) to `out_png`; returns what was drawn (points, touchdown) for the caller to print."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    missing = [e for e in REQUIRED if not rec.scalars.get(e)]
    if missing:
        raise ValueError(f"{rec.path}: the recording has no {', '.join(missing)} (recorded before mavland 0.2?): "
                         "nothing to draw a path from")
    summary = rec.summary or {}
    mn, me = (summary.get("marker_ne_m") or [0.0, 0.0])[:2]
    t_n, n = zip(*rec.scalars["/vehicle/north_m"])
    _, e = zip(*rec.scalars["/vehicle/east_m"])
    t_h, h = zip(*rec.scalars["/vehicle/altitude_m"])
    fig, ((top, alt), (sp, err)) = plt.subplots(2, 2, figsize=(11, 8))
    half = marker_size_m / 2
    top.add_patch(plt.Rectangle((me - half, mn - half), 2 * half, 2 * half, fill=False, color="k", label="marker"))
    top.add_patch(plt.Circle((me, mn), 0.2, fill=False, ls="--", color="tab:green", label="0.2 m success"))
    top.plot(e[: len(n)], n[: len(e)], color="tab:orange", lw=1.2, label="path")
    top.plot(e[0], n[0], "ko", ms=4, label="start")
    td = summary.get("touchdown_offset_ne_m")
    if td is not None:
        top.plot(me + td[1], mn + td[0], "rx", ms=9, mew=2, label=f"touchdown {summary.get('touchdown_error_m', 0) * 100:.1f} cm")
    top.set_xlabel("east [m]")
    top.set_ylabel("north [m]")
    top.set_aspect("equal")
    top.grid(alpha=0.3)
    top.legend(fontsize=8, loc="best")
    top.set_title(f"top view: {summary.get('outcome', 'incomplete recording')}")
    alt.plot(t_h, h, color="tab:blue")
    alt.set_xlabel("sim time [s]")
    alt.set_ylabel("altitude [m]")
    alt.grid(alpha=0.3)
    alt.set_title("altitude")
    for name, colour in (("vx", "tab:red"), ("vy", "tab:green"), ("vz", "tab:blue")):
        pts = rec.scalars.get(f"/setpoint/{name}") or []
        if pts:
            ts, vs = zip(*pts)
            sp.step(ts, vs, where="post", color=colour, lw=1, label=name)
    sp.set_xlabel("sim time [s]")
    sp.set_ylabel("setpoint [m/s] (body frame, down positive)")
    sp.grid(alpha=0.3)
    sp.legend(fontsize=8)
    sp.set_title("velocity setpoints")
    he = rec.scalars.get("/vehicle/horizontal_error_m") or []
    if he:
        ts, vs = zip(*he)
        err.plot(ts, [100 * v for v in vs], color="tab:purple")
    err.axhline(20, ls="--", color="tab:green", lw=1)
    err.set_xlabel("sim time [s]")
    err.set_ylabel("distance to the marker's centre [cm]")
    err.grid(alpha=0.3)
    err.set_title("horizontal error")
    fig.suptitle(Path(rec.path).name)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return {"png": str(out_png), "points": len(n), "touchdown_offset_ne_m": td, "marker_ne_m": [mn, me]}
