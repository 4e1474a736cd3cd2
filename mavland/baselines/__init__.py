"""Classical baselines (registered by name in `mavland.controller_registry`).

`aruco-pbvs`            ArUco detection + solvePnP + filter + PI velocity law (continuous velocity)
`aruco-pbvs-quantised`  the same, quantised to the policy's 9 actions

See `mavland.baselines.aruco_pbvs` and docs/BASELINE.md.
"""

from __future__ import annotations

from mavland.baselines.aruco_pbvs import (
    ArucoPBVS,
    ArucoPBVSController,
    ArucoPBVSQuantisedController,
    Command,
    MarkerDetector,
    Mode,
    PBVSConfig,
    detector_camera,
    quantise_command,
)

__all__ = [
    "ArucoPBVS",
    "ArucoPBVSController",
    "ArucoPBVSQuantisedController",
    "Command",
    "MarkerDetector",
    "Mode",
    "PBVSConfig",
    "detector_camera",
    "quantise_command",
]
