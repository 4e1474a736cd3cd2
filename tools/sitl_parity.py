"""In-process against through-MAVLink on the same episodes, under each success rule (JSON out).

    python -m tools.sitl_parity docs/results/robust/cells/ddqn__randomized_wind.json \
        docs/results/robust_sitl/cells/ddqn__randomized_wind.json --out docs/results/robust_sitl/parity.json

Both files are `mavland benchmark` cells of one controller on one suite (the first `--via inprocess`,
the second `--via sitl`); only the episode indices both hold are compared (the SITL cell usually runs
the suite's first N). Three figures, each with its Wilson 95 % interval:

  inprocess            the env's episode: landed within the success radius, and the cube rule
                       (below 0.53 m outside the cube zone) ends an episode as left_cube
  sitl                 the MAVLink flight: landed (seen disarmed on the ground) within the radius;
                       nothing ends it early (the companion hands over to AUTO.LAND at 0.2 m)
  sitl_env_rule        the same flights under the env's rule: success also needs no cube exit
                       (`env_cube_exit`, noted by the companion from the ground truth)

`difference_points` = 100 * (sitl_env_rule - inprocess): one rule, the same episodes. Exit 2 on
unreadable or mismatched cells (another controller, suite or via).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mavland.metrics import is_success, wilson_interval

ROOT = Path(__file__).resolve().parents[1]

def _rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"successes": k, "episodes": n, "success_rate": k / n if n else None, "success_ci95": [lo, hi]}


def parity(inproc: dict, sitl: dict) -> dict:
    if inproc.get("via") != "inprocess" or sitl.get("via") != "sitl":
        raise ValueError(f"need an in-process cell and a via-sitl cell, got {inproc.get('via')!r} and {sitl.get('via')!r}")
    if inproc["suite"]["name"] != sitl["suite"]["name"]:
        raise ValueError(f"different suites: {inproc['suite']['name']!r} and {sitl['suite']['name']!r}")
    a = {r["index"]: r for r in inproc["episodes_detail"]}
    b = {r["index"]: r for r in sitl["episodes_detail"]}
    common = sorted(set(a) & set(b))
    if not common:
        raise ValueError("the cells share no episode index")
    if any(a[i]["seed"] != b[i]["seed"] for i in common):
        raise ValueError("the same index has different reset seeds: not the same episodes")
    if any("env_cube_exit" not in b[i] for i in common):
        raise ValueError("the SITL cell has no env_cube_exit (made before the companion noted the cube rule): rerun it")
    n = len(common)
    k_in = sum(is_success(a[i]) for i in common)
    k_sitl = sum(is_success(b[i]) for i in common)
    k_env = sum(is_success(b[i]) and b[i]["env_cube_exit"] is None for i in common)
    flips = [i for i in common if is_success(a[i]) != (is_success(b[i]) and b[i]["env_cube_exit"] is None)]
    return {
        "tool": "tools/sitl_parity.py", "suite": inproc["suite"]["name"], "controller": sitl["controller"],
        "episodes": n, "indices": [common[0], common[-1]],
        "inprocess": _rate(k_in, n), "sitl": _rate(k_sitl, n), "sitl_env_rule": _rate(k_env, n),
        "cube_exits_sitl": sum(1 for i in common if b[i]["env_cube_exit"] is not None),
        "difference_points": round(100.0 * (k_env - k_in) / n, 2),
        "episodes_that_differ_under_one_rule": flips,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inprocess_cell")
    ap.add_argument("sitl_cell")
    ap.add_argument("--out", default="-")
    a = ap.parse_args(argv)
    try:
        doc = parity(*(json.loads(Path(p).read_text(encoding="utf-8")) for p in (a.inprocess_cell, a.sitl_cell)))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"sitl_parity: error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(doc, indent=1)
    if a.out == "-":
        print(text)
    else:
        Path(a.out).write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
