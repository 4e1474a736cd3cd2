#!/usr/bin/env python
"""A table of recipe runs (`mavland train --recipe`): per run its seed, env steps, updates, steps/s, the recipe's
wall minutes (every invocation, export and report included), and its card's report (success, median, p95 per
preset), then the median over the runs; JSON beside it.

    python -m tools.recipe_report runs/ddqn_landing_s11 runs/ddqn_landing_s12 runs/ddqn_landing_s13 \
        --json docs/figures/landing_recipe_seeds.json

Reads each run's recipe.json and its card (card/<name>.json): nothing is flown again.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path


def run_row(run_dir: Path) -> dict:
    state = json.loads((run_dir / "recipe.json").read_text(encoding="utf-8"))
    if state.get("status") != "done" or not state.get("card"):
        raise ValueError(f"{run_dir}: the recipe has not finished (status {state.get('status')!r})")
    card = json.loads(Path(state["card"]).read_text(encoding="utf-8"))
    stages = state["stages"]
    row = {"run": str(run_dir), "recipe": state["recipe"]["name"], "recipe_sha256": state["recipe"]["sha256"],
           "seed": state["seed"], "overrides": state.get("overrides", []), "onnx_sha256": card["onnx"]["sha256"],
           "env_steps": sum(s["global_step"] for s in stages), "updates": sum(s["updates"] for s in stages),
           "steps_per_s": [s["steps_per_s"] for s in stages], "wall_min": round(state["wall_s"] / 60, 2),
           "export_min": round(state.get("export_wall_s", 0.0) / 60, 2), "report": {}}
    for preset, ev in (card.get("eval") or {}).items():
        err = ev.get("touchdown_error_m") or {}  # no landing: no touchdown figures
        cm = {k: None if err.get(q) is None else round(100 * err[q], 2) for k, q in (("median_cm", "median"), ("p95_cm", "p95"))}
        row["report"][preset] = {"episodes": ev["episodes"], "seed": ev["seed"], "success_rate": ev["success_rate"], **cm}
    return row


def _median(xs: list) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def _cm(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    try:
        rows = [run_row(r) for r in args.runs]
    except (OSError, ValueError, KeyError) as exc:
        print(f"recipe_report: error: {exc}", file=sys.stderr)
        return 2
    presets = list(dict.fromkeys(p for r in rows for p in r["report"]))
    med = {"wall_min": statistics.median(r["wall_min"] for r in rows),
           "env_steps": statistics.median(r["env_steps"] for r in rows)}
    for p in presets:
        have = [r["report"][p] for r in rows if p in r["report"]]
        med[p] = {k: _median([h[k] for h in have]) for k in ("success_rate", "median_cm", "p95_cm")}
    head = "| seed | env steps | updates | steps/s | recipe min | " + " | ".join(f"{p}: success, median / p95 cm" for p in presets) + " |"
    print(head)
    print("|" + "---|" * (5 + len(presets)))
    for r in rows:
        cells = [f"{100 * r['report'][p]['success_rate']:.1f} % of {r['report'][p]['episodes']}, "
                 f"{_cm(r['report'][p]['median_cm'])} / {_cm(r['report'][p]['p95_cm'])}" if p in r["report"] else "-"
                 for p in presets]
        print(f"| {r['seed']} | {r['env_steps']:,} | {r['updates']:,} | {', '.join(f'{s:.0f}' for s in r['steps_per_s'])} | "
              f"{r['wall_min']:.1f} | " + " | ".join(cells) + " |")
    print(f"| median | {med['env_steps']:,.0f} | | | {med['wall_min']:.1f} | " + " | ".join(
        f"{100 * med[p]['success_rate']:.1f} %, {_cm(med[p]['median_cm'])} / {_cm(med[p]['p95_cm'])}" for p in presets) + " |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": "python -m tools.recipe_report " + " ".join(str(r) for r in args.runs),
                                         "runs": rows, "median": med}, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
