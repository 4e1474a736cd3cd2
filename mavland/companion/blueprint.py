"""The rerun blueprint a flight recording opens with (built in code, sent into the .rrd)."""

from __future__ import annotations

import rerun.blueprint as rrb

__all__ = ["flight_blueprint"]


def flight_blueprint(controller: bool = False) -> rrb.Blueprint:
    """The policy layout (Q-values, advantages) or, for a classical controller (`mavland fly
    --controller`), its mode and target estimate in their place."""
    if controller:
        middle = [rrb.Spatial2DView(name="camera", origin="world/vehicle/camera/image"),
                  rrb.TimeSeriesView(name="controller mode", origin="controller/mode"),
                  rrb.TimeSeriesView(name="target estimate (local NED, m)", origin="controller/target"),
                  rrb.TimeSeriesView(name="target estimate error (m)", origin="controller/target_error_m")]
    else:
        middle = [rrb.Spatial2DView(name="camera", origin="world/vehicle/camera/image"),
                  rrb.BarChartView(name="Q-values", origin="policy/q_values"),
                  rrb.BarChartView(name="advantages", origin="policy/advantages")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="world (NED)", origin="world"),
                rrb.TextLogView(name="events", origin="events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(*middle),
            rrb.Vertical(
                rrb.TimeSeriesView(name="action", origin="policy/action"),
                rrb.TimeSeriesView(name="velocity setpoint (body, m/s)", origin="setpoint"),
                rrb.TimeSeriesView(name="altitude / error (m)", origin="vehicle"),
                rrb.TimeSeriesView(name="latency (ms)", origin="timing"),
                rrb.TextLogView(name="flight mode / armed", origin="status"),
                *([rrb.TextLogView(name="controller mode", origin="controller/mode_log")] if controller else []),
            ),
            column_shares=[3, 2, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=False,
    )
