"""Per-cell breakdown of a `mavland benchmark --via sitl` folder for docs/PRECLAND.md (Markdown on stdout).

    python -m tools.precland_report OUT            # OUT = the benchmark's --out folder (OUT/cells/*.json)

Besides the benchmark's own table it separates the episodes the harness lost (outcome
`sitl_link_lost`: the companion's link-loss rule fired, the vehicle was not judged) from the flown
ones, and adds the horizontal error at the offboard hand-over altitude (CG 0.20 m; for precland the
same instant of its descent) next to the touchdown error.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

SUCCESS_RADIUS_M = 0.2  # the benchmark's success radius (mavland.metrics: landed within 0.2 m)


def _pct(v: list[float], q: float) -> float:
    v = sorted(v)
    k = (len(v) - 1) * q
    f = int(k)
    c = min(f + 1, len(v) - 1)
    return v[f] + (v[c] - v[f]) * (k - f)


def _cm(v: list[float]) -> str:
    if not v:
        return "-"
    return f"{100 * statistics.mean(v):.1f} / {100 * statistics.median(v):.1f} / {100 * _pct(v, 0.95):.1f}"


def main(out: str) -> int:
    rows = []
    for f in sorted(Path(out, "cells").glob("*.json")):
        d = json.loads(f.read_text(encoding="utf-8"))
        eps = d["episodes_detail"]
        lost = sum(1 for e in eps if e["outcome"] == "sitl_link_lost")
        landed = [e for e in eps if e["outcome"] == "landed"]
        ok = [e for e in landed if e["touchdown_error_m"] <= SUCCESS_RADIUS_M]
        td = [e["touchdown_error_m"] for e in landed]
        ho = [e["handover_error_m"] for e in landed if e.get("handover_error_m") is not None]
        t = [e["time_s"] for e in landed]
        label, suite = f.stem.split("__")
        rows.append(f"| {label} | {suite} | {len(eps)} | {lost} | {len(ok)} / {len(eps) - lost} | {_cm(td)} | {_cm(ho)} "
                    f"| {statistics.mean(t) if t else float('nan'):.1f} |")
    print("| controller | suite | episodes | harness link-lost | success / flown | touchdown error mean / median / p95 cm "
          "| error at CG 0.20 m mean / median / p95 cm | time to CG 0.20 m s |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1]))
