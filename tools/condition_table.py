"""Per-condition table (markdown) of a `mavland benchmark` output folder: one row per suite condition,
one column group per controller (success / Wilson 95 % / touchdown median), plus the JSON behind it.

    python -m tools.condition_table docs/results/robust [--json docs/results/robust/conditions.json]

Reads `<out>/cells/*.json` (in-process and via-SITL cells alike); prints the markdown on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def rows(out_dir: Path) -> tuple[list[str], dict[tuple[str, str], dict[str, dict]]]:
    labels: list[str] = []
    table: dict[tuple[str, str], dict[str, dict]] = {}
    for f in sorted((out_dir / "cells").glob("*.json")):
        d = json.loads(f.read_text(encoding="utf-8"))
        label = f.name.split("__")[0]
        if label not in labels:
            labels.append(label)
        for cond, v in d["per_condition"].items():
            td = v.get("touchdown_error_m") or {}
            table.setdefault((d["suite"]["name"], cond), {})[label] = {
                "successes": v["successes"], "episodes": v["episodes"], "success_ci95": v["success_ci95"],
                "touchdown_median_m": td.get("median"), "outcomes": v["outcomes"]}
    return labels, table


def markdown(labels: list[str], table: dict[tuple[str, str], dict[str, dict]]) -> str:
    head = "| suite | condition | " + " | ".join(f"{lab}: success (95 % CI), median" for lab in labels) + " |"
    lines = [head, "|---|---|" + "---|" * len(labels)]
    for (suite, cond), cells in table.items():
        out = []
        for lab in labels:
            c = cells.get(lab)
            if c is None:
                out.append("-")
                continue
            lo, hi = c["success_ci95"]
            med = c["touchdown_median_m"]
            out.append(f"{c['successes']}/{c['episodes']} ({100 * lo:.0f}-{100 * hi:.0f}), "
                       + ("-" if med is None else f"{100 * med:.1f} cm"))
        lines.append(f"| {suite} | {cond} | " + " | ".join(out) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if not (a.out_dir / "cells").is_dir():
        print(f"condition_table: error: no cells in {a.out_dir}/cells", file=sys.stderr)
        return 2
    labels, table = rows(a.out_dir)
    print(markdown(labels, table))
    if a.json:
        a.json.write_text(json.dumps({f"{s}/{c}": v for (s, c), v in table.items()}, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
