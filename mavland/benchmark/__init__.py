"""Landing benchmark: controllers x suites x episodes -> per-cell JSON, summary, Markdown table, PNGs.

    from mavland.benchmark import run_benchmark, parse_controller
    run_benchmark([parse_controller("aruco-pbvs"), parse_controller("ddqn=policy:policies/ddqn.json")],
                  ["paper", "wind"], out_dir="out/benchmark", episodes=40, workers=2)

Controllers (`parse_controller`): a registered controller name (`aruco-pbvs`,
`aruco-pbvs-quantised`, `oracle`, ...), `policy:CARD.json` (ONNX policy card), or
`checkpoint:CKPT.pt`; prefix `LABEL=` to name it in the table (default: the name / file stem).

Episodes: episode i of suite S runs condition i % len(conditions) with reset seed
`episode_seed(S.seed, i)` (`mavland.suites`), through `mavland.evaluate.run_episode` on a
`LandingEnv` built from the condition's config, so every controller flies the very same episodes
and a result does not depend on the number of workers. Statistics come from
`mavland.metrics.summarize_episodes` (success = landed within `SUCCESS_RADIUS_M`, Wilson 95% interval,
touchdown error, time to land, env `marker_lost` outcomes); controllers that keep episode
statistics (`episode_stats()`, the baselines do) add detector-loss events and failsafes.

Outputs under `out_dir`:
  cells/<controller>__<suite>.json   one per cell: summary, per-condition summaries, episodes
  summary.json                       every cell in out_dir/cells (so separate runs accumulate)
  results.md                         the Markdown table, rendered from summary.json alone
  success_by_suite.png               success rate (Wilson 95% bars) by suite, per controller
  touchdown_error.png                touchdown-error distributions by suite, per controller
  touchdown_scatter.png              where each cell's episodes touched down, CEP50 / CEP95 (mavland.landing_plots)

The package, one concern a module: `cells` (controller specs, in-process episode jobs, a cell's document),
`via_sitl` (the episodes through MAVLink: a SITL process per episode, the companion here), `reports` (summary,
table, charts); `run_benchmark` here runs the cells one way or the other and then the reports. Every public name
is importable from `mavland.benchmark`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mavkit.atomic import atomic_write_text
from mavland.benchmark.cells import (
    SCHEMA,
    ControllerSpec,
    _cell_doc,
    cell_filename,
    machine_info,
    parse_controller,
    run_cells,
    summarize_cell,
)
from mavland.benchmark.reports import plot_charts, render_table, table_row, write_reports
from mavland.benchmark.via_sitl import (
    SitlPortsBusy,
    episode_world_toml,
    free_sitl_instance,
    run_cells_sitl,
    run_sitl_episode,
    sitl_unsupported,
)
from mavland.suites import Suite, load_suite

__all__ = [
    "SCHEMA",
    "ControllerSpec",
    "parse_controller",
    "run_benchmark",
    "run_cells",
    "summarize_cell",
    "write_reports",
    "render_table",
    "table_row",
    "plot_charts",
    "machine_info",
    "cell_filename",
    "run_sitl_episode",
    "run_cells_sitl",
    "episode_world_toml",
    "sitl_unsupported",
    "free_sitl_instance",
    "SitlPortsBusy",
]


def run_benchmark(specs: Sequence[ControllerSpec], suites: Sequence[str | Suite], out_dir: str | Path,
                  episodes: int | None = None, workers: int = 1, via: str = "inprocess",
                  progress: Callable[[int, int], None] | None = None, sitl_speed: float | None = None,
                  sitl_lockstep: bool = True, ray: str | None = None, flight_logs: bool = False) -> dict[str, Any]:
    """Run the cells, write one JSON per cell, then the summary, table and charts of out_dir.

    `via="sitl"`: every episode through the MAVLink SITL and the companion (`run_sitl_episode`),
    `workers` pairs at once, in lockstep unless `sitl_lockstep=False` (then paced at `sitl_speed`,
    default 3x real time); cells are written as `<label>@sitl__<suite>.json` so they sit beside the
    in-process cells of the same controller. `flight_logs`: each SITL episode also leaves its .tlog and .ulg
    beside its other files under `out_dir/sitl/<label>/`."""
    if via not in ("inprocess", "sitl"):
        raise ValueError(f"via={via!r}: use 'inprocess' or 'sitl'")
    if ray is not None and via != "inprocess":
        raise ValueError("ray: only in-process episodes run on Ray (not --via sitl)")
    if flight_logs and via != "sitl":
        raise ValueError("flight logs (.tlog, .ulg) come from SITL flights: add --via sitl")
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"controller labels must be unique, got {labels}")
    suite_objs = [s if isinstance(s, Suite) else load_suite(s) for s in suites]
    out = Path(out_dir)
    (out / "cells").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if via == "sitl":
        res = run_cells_sitl(specs, suite_objs, episodes, out / "sitl", progress, sitl_speed, sitl_lockstep, workers,
                             flight_logs=flight_logs)
        specs = [ControllerSpec(f"{s.label}@sitl", s.kind, s.ref) for s in specs]
    else:
        res = run_cells(specs, suite_objs, episodes, workers, progress, ray=ray)
    wall = time.perf_counter() - t0
    n_cells = len(res)
    for (ci, si), recs in res.items():
        doc = _cell_doc(specs[ci], suite_objs[si], recs, wall / max(1, n_cells), workers, via)
        atomic_write_text(out / "cells" / cell_filename(specs[ci].label, suite_objs[si].name), json.dumps(doc, indent=1) + "\n")
    summary = write_reports(out)
    n_eps = sum(len(v) for v in res.values())
    summary["last_run"] = {"wall_s": wall, "episodes": n_eps, "workers": workers,
                           "episodes_per_min": 60.0 * n_eps / wall if wall > 0 else None}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary
